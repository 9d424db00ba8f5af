# The synthetic sequence generated for input=demo (and the defaults of `gtr synth`).
object: box        # box | can | bottle | spray | drill | dino | ycb:CrackerBox | ycb:MustardBottle | ...
frames: 60
seed: 0
noise: none        # none | real
width: 640
height: 480
