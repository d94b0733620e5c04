# point_nd3: the paper's experiment (appendix A), made by `goid params --env point_nd3`.
# `ros2 launch goid_curriculum goid_launch.py env:=point_nd3` reads it; so does any node with
# `--ros-args --params-file config/point_nd3.yaml`. Keys are fully qualified node names.
/curriculum:
  ros__parameters:
    env: point_nd3
    generator: perturbation
    labeling: training
    seed: 0
    coverage_every: 5
    coverage_rollouts: 3
    sim_namespace: /sim
    sim_namespaces:
    - /sim
    checkpoint_dir: bags/point_nd3/checkpoint
/learner:
  ros__parameters:
    env: point_nd3
    iterations: 500
    seed: 0
    updates_per_iteration: 5
    samples_per_update: 0
    num_goid: 200
    num_easy: 100
    sim_namespaces:
    - /sim
    checkpoint_dir: bags/point_nd3/checkpoint
    resume: false
    value_baseline: mlp
/recorder:
  ros__parameters:
    output: bags/point_nd3/bag
/sim/sim_node:
  ros__parameters:
    env: point_nd3
    seed: 0
