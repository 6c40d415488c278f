crops:
  0:
    fill: 109
    x: 37
    y: 318
  1:
    fill: 120
    x: 366
    y: 194
  2:
    fill: 115
    x: 331
    y: 290
  3:
    fill: 127
    x: 163
    y: 120
  4:
    fill: 87
    x: 545
    y: 448
  5:
    fill: 103
    x: 571
    y: 273
  6:
    fill: 80
    x: 655
    y: 223
  7:
    fill: 98
    x: 599
    y: 154
  8:
    fill: 62
    x: 772
    y: 190
  9:
    fill: 105
    x: 658
    y: 403
  10:
    fill: 88
    x: 403
    y: 83
  11:
    fill: 101
    x: 111
    y: 407
  12:
    fill: 74
    x: 840
    y: 377
  13:
    fill: 103
    x: 910
    y: 0
  14:
    fill: 106
    x: 92
    y: 0
  15:
    fill: 87
    x: 75
    y: 359
image_size:
- 1600
- 1200
