"""Simulation: the procedural walker, the waist camera's observation of it, synthetic RGB-D rendering.

Walker: `simulator` (the `Motion`, whole walks and sessions) over `subject`, `commands`, `footsteps` and
`body`, with `gait_stats` to measure it. Camera: `observe`. Rendering: `render` (the frame and session
API) over `raycast`, `shading` and `depth_noise`.
"""
