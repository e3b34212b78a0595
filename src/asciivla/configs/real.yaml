# asciivla real-world perception defaults (asciivla perceive / deploy --config real.yaml).
# HSV values are OpenCV units: H 0..179 (degrees / 2), S and V 0..255.
format_version: 1

calibration: null          # camera JSON from `asciivla calibrate camera` (null: no undistortion)
parallax: null             # gripper parallax JSON from `asciivla calibrate parallax` (null: no correction)

workspace:
  width_cm: 144.0          # the AprilTag-bounded region, warped to 1920 x 1080 px
  height_cm: 81.0
  tag_family: tag36h11
  # Tag ID at each workspace corner, as seen in the canvas (x right, y down). Each tag lies OUTSIDE
  # the workspace, diagonally off its corner, with one of its own corners touching the workspace
  # corner (the tag corner nearest the workspace centre is the workspace corner).
  tag_ids: {top_left: 0, top_right: 1, bottom_right: 2, bottom_left: 3}
  tag_size_cm: 8.0         # printed black-square side: perceive refuses frames whose tags are not this size (docs/real_world.md)

masks:
  flatten_light: true      # divide V by the local background level (lighting gradient, vignetting)
  background_v: 128        # ...and scale it so the background reads this V
  red:   {h: [[0, 12], [168, 180]], s_min: 120, v_min: 70}
  green: {h: [[38, 85]], s_min: 100, v_min: 50}
  blue:  {h: [[95, 132]], s_min: 110, v_min: 50}
  white: {s_max: 55, v_min: 180}        # the gripper
  dark:  {v_max: 80}                    # black obstacles
  other: {s_min: 110, v_min: 60}        # any other saturated hue (yellow, purple, ...) is an obstacle too

denoise:
  open_px: 3               # morphological opening kernel (canvas px), removes speckle
  close_px: 5              # closing kernel, fills pinholes
  min_area_px: 150         # connected components smaller than this (canvas px^2) are dropped
  gripper_close_px: 21     # closing of the white mask before taking its largest component
  gripper_min_area_px: 2000

gripper:
  scale_radius_by_model: true   # shrink the apparent radius by the parallax model's local scale

# Nominal colours of the recomposed canvas (what asciivla.core.ascii.encode classifies like the simulator).
colors:
  background: [128, 128, 120]
  red: [215, 45, 45]
  green: [50, 175, 70]
  blue: [50, 90, 215]
  gripper: [240, 240, 240]
  obstacle: [45, 45, 50]
