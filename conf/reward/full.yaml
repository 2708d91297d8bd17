# @package world.reward
# The paper's reward: adaptive desired speed, position and rotation terms (RewardSpec's defaults).
