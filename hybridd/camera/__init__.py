"""Camera tracking (the seed paper's section V): a camera rigidly mounted on the fixture.

The camera is calibrated against the tracker by the same AX = ZB as the
magnetic receiver (the paper's Table II: `T_TT` becomes `T_fixture_camera`,
and `T_Rab` the camera's own motion between two images, from the
calibration target's pose in each image).

Modules, one job each:

- `pinhole`: the camera model (K_px, OpenCV distortion, image size) and rays.
- `scene`: the known test scene: a textured machine-sized box and a
  chessboard target on the floor.
- `render`: a small ray-casting renderer (numpy + OpenCV, no GPU) of the scene.
- `synthetic`: rendered calibration sequences with the tracker's noise on the
  fixture poses (test data, generated on the fly).
- `target`: chessboard detection (findChessboardCorners + cornerSubPix).
- `intrinsics`: K and distortion by calibrateCamera; the target's pose per image.
- `extrinsics`: `T_fixture_camera` by AX = ZB (`hybridd.calibration.handeye`).
- `poses`: the POSES.jsonl file (fixture pose and time stamp per image).
- `tracking`: the camera's world pose at an image's stamp (fixture stream
  interpolated, times `T_fixture_camera`).
- `pipeline`: detection -> intrinsics -> extrinsics, one call (`calibrate_camera`).
- `calfile`: the camera calibration file (TOML).
- `triangulate`: midpoint and DLT triangulation with tracked poses, reprojection
  and epipolar (Sampson) errors.
- `reconstruct`: sparse tracks and dense plane sweeps (fronto-parallel and
  horizontal), patch refinement, per-point covariance; PLY output.
- `coverage`: how much of the box's visible surface a cloud covers (the
  reconstruction benchmark's figure).
- `images`: reading the commands' image files; the message when OpenCV is missing.
- `picture`: top and side views of a point cloud, with the true box if known.

The live side (a camera as a tracked component of the daemon) is
`hybridd.fusion.rigid_mount` and `hybridd.daemon.pose_at`.

OpenCV (the `camera` extra, `opencv-python-headless<5`; the test extra has
it too) is imported inside the functions that use it, so importing these
modules, and the `hybridd` command, works without it.
"""
