"""One robot (`swarmbed agent --id K`): its own OS process, its own asyncio event loop.

It knows only `scenario.agent_view(K)` — its id, role, start state, parameters, seed —
and what arrives on its own topics: `robot/K/sense` (its sensors) and `radio/rx/K`
(the packets it hears). Each sense frame is one 50 Hz control cycle: the robot's
controller turns the frame and the packets into relative pitch, roll, yaw and thrust
(`robot/K/cmd`), packets of at most 10 bytes (`radio/tx/K`) and telemetry for the log
(`robot/K/telemetry`).

The controller is the user's (docs/controllers.md), in layers (pyproject.toml's contract):
  controller           the API: Robot, Command, Outgoing; the built-ins' names
  runner               the shell's side: load, check each command, fail safe
  shell, process, pack the process shells (one robot; several)
  brain                the paper's algorithm as two controllers ("swarm", "paper") made of roles

Sect. III-A, goal-directed flight, one module per concept:
  frames               eqs. 1-3: δ = α − β − 180°, the beacon/explorer frames
  velocity_control     eqs. 7-9: low-pass-filtered position, the discrete velocity PID
  yaw_control          eq. 10: yaw PD
  waypoints            eq. 11: waypoint P controller, ε, loiter, R_t filtering
  obstacle_avoidance   eqs. 12-13: the potential field of N = 8 proximity ranges
  altitude_control     the altitude PID
  flight               eqs. 4-6: the sum
  beacon_selection     the reference beacon, and when to switch
Sect. III-B, the swarm:
  sectors              local navigation: empty, obstacle and beacon sectors
  hop_counts           forwards, reverse and event gradients, RH_MAX
  swarm                a beacon's signals and redeployment; an explorer's long-range navigation
the roles of the built-in controllers, one a module:
  beacon_role          the paper's beacon: answers explorers with β and d^b
  explorer_role        the paper's explorer: its modes and their one transition table
  swarm_beacon_role    a beacon running the swarm (hop counts, expansion, redeployment)
  swarm_explorer_role  the swarm's rules for that explorer (gradients, free spots, fail-safe)
  role_io              what a role hears and returns
and around them:
  packets              every robot-to-robot packet of the built-ins (≤ 10 bytes)
  (the parameters, `[agent]`, are swarmbed.core.agent_params: the scenario owns them)
"""
