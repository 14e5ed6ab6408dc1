# The VLASH paper's LIBERO protocol (Sec. "LIBERO", Table "Performance on LIBERO"): the four
# suites (Spatial, Object, Goal, Long = libero_10; 10 tasks each), execution horizon K = 5,
# inference delays Δ = 0..4 control steps (the simulated clock: an inference takes exactly Δ
# steps), Sync (at Δ = 0) against VLASH. Needs LIBERO (`pip install 'lerobot[libero]'`), a
# GPU and a fine-tuned checkpoint (a vlash train output, or any LeRobot pi05 / smolvla /
# ... LIBERO checkpoint):
#
#   vlash eval --config_path=configs/eval/libero_paper.yaml --policy.path=OUTPUT_DIR
#
# Any key can be overridden on the command line (--env.task=libero_10, --n_episodes=10, ...).
env:
  type: libero
  task: libero_spatial,libero_object,libero_goal,libero_10
  control_mode: relative        # delta end-effector actions (LIBERO's OSC controller)
  obs_type: pixels_agent_pos    # agentview + wrist cameras, robot state
policy:
  device: cuda
methods: [sync, vlash]
delays: [0, 1, 2, 3, 4]
execution_horizon: 5
n_episodes: 50                  # per task (LIBERO's standard 50 initial states per task)
batch_size: 10                  # envs per vector env
seed: 1000                      # lerobot-eval's default
out: outputs/eval/libero
# The roll-forward of a LeRobot checkpoint without vlash.json (a vlash checkpoint's own action
# space wins unless this is given): LeRobot's LIBERO state is eef position (3) + axis-angle (3)
# + gripper qpos (2); actions are OSC deltas in [-1, 1] (robosuite scales them to 0.05 m and
# 0.5 rad) and a gripper command. The monitor reports how far this estimate is off per point.
action_space:
  kinds: [delta, delta, delta, delta, delta, delta, discrete]
  state_source: [0, 1, 2, 3, 4, 5, -1, -1]
  scale: [0.05, 0.05, 0.05, 0.5, 0.5, 0.5, 1.0]
