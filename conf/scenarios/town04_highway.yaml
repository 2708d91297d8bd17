# The oscillation measure (Osc.): town04's highway loop, no intersections, each start driven
# for duration_s along the loop in both directions and both lanes.
town: town04
version: 1
duration_s: 60.0
scenarios:
- {start: "hw+:0", lane: 0, s: 10.0}
- {start: "hw+:2", lane: 1, s: 10.0}
- {start: "hw+:4", lane: 0, s: 10.0}
- {start: "hw+:6", lane: 1, s: 10.0}
- {start: "hw-:1", lane: 0, s: 10.0}
- {start: "hw-:3", lane: 1, s: 10.0}
- {start: "hw-:5", lane: 0, s: 10.0}
- {start: "hw-:7", lane: 1, s: 10.0}
- {start: "hw+:1", lane: 0, s: 10.0}
- {start: "hw-:6", lane: 1, s: 10.0}
