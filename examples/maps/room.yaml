image: room.pgm
mode: trinary
resolution: 0.05
origin: [-1.0, -0.5, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
footprint: {front: 0.35, rear: 0.15, width: 0.4, margin: 0.05}
