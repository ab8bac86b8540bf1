policy_node:
  ros__parameters:
    checkpoint: ""              # policy checkpoint (forceband policy train --out); required
    variant: ""                 # refuse a checkpoint of another variant: force, continuous, binary ("" = any)
    scene: ""                   # scene.yaml (camera, T_base_scene); "" = forceband_driver/config/sim_scene.yaml
    object: ""                  # object to manipulate; "" = the one object besides "target" in the object poses
    rate_hz: 125.0              # EndEffectorAction rate: the arm's servo rate (arm_node rate_hz)
    image_timeout_s: 0.5        # hold the last action when the newest camera image is older than this
    pose_timeout_s: 0.2         # ... the TCP pose
    gripper_timeout_s: 0.5      # ... the gripper state
    force_timeout_s: 0.2        # ... the fingertip grip force
    objects_timeout_s: 0.5      # ... the object poses
    temporal_ensemble_coeff: -1.0   # ACT temporal ensembling weight exp(-m i) over overlapping chunks; < 0 = the newest chunk alone
    noise_scale: 0.0            # scale of the flow's starting noise: 0 integrates from its centre (one deterministic chunk), 1 samples the learned distribution
    threads: 1                  # torch CPU threads for inference
    seed: 0                     # flow-matching noise seed (no effect at noise_scale 0)
    diagnostics_period_s: 1.0   # status to /diagnostics this often (and on every change)
