# No traffic-light state loss (Table 1, "No TL state").
name: notl
light_state: false
