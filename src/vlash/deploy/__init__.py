"""`vlash run`: a trained policy on a LeRobot robot (or the simulated one), in any mode.

vlash.deploy.config    RunConfig (draccus: YAML + --a.b=c; --robot.type through LeRobot)
vlash.deploy.features  what the robot provides vs what the policy reads: one error
vlash.deploy.loading   --policy.path -> policy, action space, trained offsets
vlash.deploy.robot     the engine's view of the robot: stop, hold, dry run, display
vlash.deploy.run       run(cfg) -> RunResult; main(argv) -> exit status
"""
