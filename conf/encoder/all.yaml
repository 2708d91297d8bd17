# All affordance losses (the paper's encoder).
name: all
