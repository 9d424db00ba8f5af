# The benchmark's sequences: 120 frames at 640x480, as in the issue's tables.
object: box
frames: 120
seed: 0
noise: none
width: 640
height: 480
turn_deg: 360.0    # turntable yaw over the first 3/4 of the frames
tilt_deg: 110.0    # then a tilt that shows the bottom
variety: classic   # classic (fixed print per class) | random (shape, print, light, table, shadows per seed)
occluder: none     # none | hand (a hand sweeping in front; the masks exclude it)
