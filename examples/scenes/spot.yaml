# A red laser pointer on a concrete-like wall 2 m in front of the inspection camera.
# laserkit render examples/scenes/spot.yaml -o out/
seed: 1
cameras:
  - name: cam1
    preset: inspect-2592
    pose: {position_mm: [0, 0, 0], look_at_mm: [0, 0, 1000]}
surfaces:
  - type: plane
    name: wall
    pose: {position_mm: [0, 0, 2000], euler_deg: {seq: x, angles: [180]}}
    albedo: 0.55
    texture: {type: noise, amplitude: 0.05, scale_mm: 40}
lasers:
  - {type: beam, name: r1, color: red, origin_mm: [80, -60, 0], direction: [0, 0, 1],
     power_mw: 0.02, waist_radius_mm: 0.8, divergence_mrad: 0.3}
lighting: {ambient_mw_mm2: 0.012}
sensor: {saturation_mw_mm2: 0.02}
