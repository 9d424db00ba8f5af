# gtr — main configuration. Every swappable stage is a config group; see README "Configuration".
defaults:
  - tracker: auto
  - refine: icp
  - pgo: "off"
  - spin: "on"
  - recon: gs_tsdf
  - ray: local
  - synth: demo
  - _self_

# A sequence folder in the BundleSDF / YCBInEOAT layout, or "demo" for a generated synthetic sequence.
input: ???
# The run folder; also Hydra's run directory, so the resolved config lands in ${output}/.hydra.
output: runs/${now:%Y-%m-%d_%H-%M-%S}
# Decode every image up front to catch corrupt files (turn off only for trusted, very long sequences).
validate_images: true
# Frame 0's mask from a prompt instead of masks/<first>.png: box:x0,y0,x1,y1 or point:u,v (pixels; on the
# command line first_mask=[x0,y0,x1,y1] or first_mask=[u,v], a bare comma would start a Hydra sweep);
# written to ${output}/first_mask.png with first_mask_overlay.png to check it. Frames without a mask are propagated.
first_mask: null
depth_scale: 0.001            # metres per unit of the input depth PNGs (1 mm: RealSense, Azure, Orbbec; TUM: 0.0002)
# Where the real YCB meshes live (used by synth.object=ycb:NAME).
ycb_dir: ${oc.env:GTR_YCB_DIR,../shared/data/ycb}
progress: true
# Another run holds this output folder: refuse at once (false) or wait for it to finish (true).
wait: false
# Gaussian rasterizer: torch (CPU reference, compiled compositing kernel) or gsplat (CUDA only).
render: torch

hydra:
  run:
    dir: ${output}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  output_subdir: null   # .hydra/ is written by gtr itself, under the run-folder lock
