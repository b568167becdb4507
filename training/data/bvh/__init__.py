"""Real motion capture in: a BVH clip becomes the same `Motion` the gait simulator produces, then a session.

Steps (docs/bvh.md explains each choice), one module each:

1. Read the file (`kinematics.read_bvh`: any channel order, 3 or 6 channels, End Sites, position channels
   on every joint) and take every joint's local pose per frame.
2. `resample`: the local poses from the file's rate to the session rate (30 fps by default), rotations by
   slerp, translations linearly; then forward kinematics of the whole skeleton at the new times.
3. `joints`: the legs and the pelvis by name (`_L`/`_R` suffixes, `Left`/`Right` prefixes, short `l`/`r`
   prefixes, namespaces such as `mixamorig:`), or an explicit mapping.
4. `motion`: up axis and units from the legs, the floor from the feet, the waist and foot frames, the
   world re-anchored under the waist at frame 0 (`motion_from_clip` -> `BvhMotion`).
5. `segments`: segment classes from the heading curve (stand, straight, turn left, turn right, other),
   not the name.
6. `batch`: `build_session` (training/data/session.py) puts the same waist camera and markers on it as
   the simulator (`session_from_bvh`); `import_files` imports many files and reports on them.
"""
