# The profiler: a mono camera above a belt with two cork slabs, crossed by a red laser sheet.
# laserkit render examples/scenes/belt.yaml -o out/
seed: 2
cameras:
  - name: profiler
    preset: mono-640
    pose: {position_mm: [0, -150, 400], look_at_mm: [0, 0, 0], up: [0, 1, 0]}
surfaces:
  - {type: plane, name: belt, albedo: 0.3}
  - {type: box, name: cork1, pose: {position_mm: [-40, 0, 10], euler_deg: {seq: z, angles: [20]}},
     size_mm: [80, 30, 20], albedo: [0.62, 0.45, 0.3], texture: {type: noise, amplitude: 0.15, scale_mm: 3}}
  - {type: box, name: cork2, pose: {position_mm: [50, 10, 6], euler_deg: {seq: z, angles: [-35]}},
     size_mm: [60, 25, 12], albedo: [0.62, 0.45, 0.3], texture: {type: noise, amplitude: 0.15, scale_mm: 3}}
lasers:
  - {type: sheet, name: line, color: red, origin_mm: [0, 0, 450], direction: [0, 0, -1], fan_axis: [1, 0, 0],
     fan_angle_deg: 70, power_mw: 40, thickness_mm: 0.3, divergence_mrad: 0.5, waist_distance_mm: 450}
lighting: {ambient_mw_mm2: 0.004}
sensor: {mono: true, saturation_mw_mm2: 0.06}
