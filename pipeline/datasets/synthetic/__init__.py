"""The embedded synthetic driving-stereo benchmark: procedural street scenes, exact ground truth.

A rectified stereo rig looks down a street: the left camera sits at the origin, the right camera
at +B along x (x right, y down, z forward, metres). A world point at depth Z is seen at column
u_left = cx + f * X / Z and u_right = cx + f * (X - B) / Z, so its disparity is
d = u_left - u_right = f * B / Z > 0, with no approximation.

Scenes are made of a ground plane (road with lane markings, sidewalks, verge), roadside
buildings, walls and trees at varying lateral offsets with gaps, vehicles (boxes with a cabin,
wheels, lights, a shadow) from about 3 m to beyond 100 m, a far backdrop of hills a few hundred
metres away, and sky. Each view is rendered by casting one ray per pixel centre through all
primitives at once (numpy), so depth is exact per pixel. Every surface is textured as a function
of the WORLD point it shows, never of the pixel, so both views see the same texture at the same
point and matching is possible. Texture is band-limited to the pixel footprint at the point's
depth: noise octaves finer than about two pixels there are faded out, and stripes (lane
markings, windows, tiles) are box-filtered over the footprint; far surfaces therefore do not
alias differently in the two views.

Default rig and why:
- 128 x 416 px, f = 360 px, B = 1.08 m: f * B = 389 px*m, the KITTI 2015 relation between
  disparity and depth (80 m ~ 4.9 px, 20 m ~ 19 px, 5 m ~ 78 px), at about a third of KITTI's
  resolution so that a CPU pipeline stays fast. The horizontal field of view is 60 degrees
  (KITTI: 81). The default model's max disparity of 128 px is reached at 3.0 m.
- Camera 1.65 m above the road, as KITTI's. The principal point row cy = 0.09 * H (11.5 px)
  puts the horizon high in the frame: the frame is the lower part of a KITTI frame, the part its
  LiDAR ground truth covers (KITTI's ground truth ends a few degrees above the horizon, ~12 px
  at f = 360). The bottom row shows the road at f * h / (H - 1 - cy) ~ 5.1 m; as in KITTI, 29 %
  of the rows below the horizon show road beyond 20 m.

Ground truth, as in KITTI 2015: disp_occ_0 holds f * B / Z of the left view on every pixel that
is not sky (dense), or with `sparse=True` only on LiDAR-like scan lines; disp_noc_0 is disp_occ_0
minus the pixels hidden in the right view or outside its frame, decided by casting a ray from
the right camera to each left point. obj_map holds one value 1..255 per visible vehicle.

Scene statistics (horizon row, vehicle count and distances, building offsets, trees on the
sidewalks) are chosen so that the pixel distribution is close to KITTI 2015's (paper Table 1:
fg 14.9 % <= 20 m, 1.9 % > 20 m; bg 64.8 % <= 20 m, 18.4 % > 20 m);
`pipeline.pixel_statistics.pixel_statistics` measures it (about 14.8 / 2.0 / 64.1 / 19.2 % over 100
default images each of seeds 7 and 2021).

Deterministic: image i of a config is drawn from numpy's Generator seeded with (seed, i), so the
same config writes byte-identical files, and any subset of images can be rendered alone.

Submodules, each importing only those above it:
- `synth_config`: SynthConfig, what to render (every value checked when it is made).
- `scene`: the Scene type, the surface codes of a cast ray and the box materials.
- `vehicle_shapes`: vehicle class shares and sizes, paints, the boxes one vehicle is built of.
- `scene_sampling`: make_scene, drawing scene i from its own generator in named steps.
- `ray_casting`: cast_rays, the first hit and exact depth of each pixel's ray.
- `texture`: band-limited noise and box-filtered stripes, bands and discs.
- `shading`: shade, the colour of every hit as a function of the world point.
- `stereo_pair`: render_scene / render_example, both views and right-view visibility.
- `dataset_writer`: ground truth, the KITTI 2015 files, render_dataset.
"""

# What callers use; everything else is reached through its submodule.
from pipeline.datasets.synthetic.dataset_writer import (
    OutputFolderError,
    image_id,
    render_dataset,
    scan_line_rows,
)
from pipeline.datasets.synthetic.scene_sampling import make_scene
from pipeline.datasets.synthetic.stereo_pair import render_example
from pipeline.datasets.synthetic.synth_config import SynthConfig, SynthConfigError

__all__ = [
    "OutputFolderError",
    "SynthConfig",
    "SynthConfigError",
    "image_id",
    "make_scene",
    "render_dataset",
    "render_example",
    "scan_line_rows",
]
