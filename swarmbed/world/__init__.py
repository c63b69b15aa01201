"""The world server: the only holder of ground truth (`swarmbed world`).

It reads the resolved scenario, and each 20 ms control tick (docs/architecture.md, Time):
publishes `truth` (every robot's true state), `clock` and each live robot's
`robot/K/sense` (IR detections of other robots — id, range, clockwise bearing,
elevation, all noisy —, 8 proximity ranges, altitude, ceiling distance, flags,
battery); collects each robot's `robot/K/cmd`; tells the radio which robots answered
(`barrier`) and waits for its `radio/tick`; then steps the physics at 500 Hz:
pymunk in the plane, altitude and attitude of its own, perching, crashes, batteries.
It also publishes `events` (crash, perched, landed, robot_lost, fault, ...).

  (its parameters, `[world]`, are swarmbed.core.world_params: the scenario owns them)
  physics     the 2.5-D airframe: attitude response, thrust, drag, drift, pymunk plane
  contact     floor, ceiling, perching, crashes
  energy      batteries
  ir_sensor   the IR relative positioning sensor (eq. 2's clockwise bearings)
  proximity   the 8 proximity ranges (eq. 12) and the distance scanner
  world       `World`: all of the above behind apply/step/sense/truth
  process     the thin process shell (lockstep barrier or real-time pacing)
  bench       the world's micro-benchmark
"""
