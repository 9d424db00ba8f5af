# The benchmark's sequences: 120 frames at 640x480, as in the issue's tables.
object: box
frames: 120
seed: 0
noise: none
width: 640
height: 480
