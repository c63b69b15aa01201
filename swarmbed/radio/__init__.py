"""The radio emulator: the only way robots can talk (`swarmbed radio`).

It hears `radio/tx/K` for every robot (the key, never the packet, names the sender),
takes positions from `truth`, and publishes on `radio/rx/J` what robot J hears, with
the sender id, medium and tick added. One lockstep tick: when the world's `barrier`
for tick n names the robots that answered and how many packets each sent, and all of
those packets are in, the channel gates them against truth n — range per medium
(`radio` range-gated and attenuated by walls, `ir` line of sight), size (10 bytes),
loss (Bernoulli, Gilbert–Elliott, distance), budget, blackouts, partitions — and
delivers them at n + 1 in a deterministic order; `radio/tick` tells the world who got
what. Counters by reason go to summary.json and drops to the event log.

  (its parameters, `[radio]`, are swarmbed.core.radio_params: the scenario owns them)
  propagation  who is in range of whom, per medium
  loss         loss models, seeded
  gate         the pure gate: (packet, sender, receiver, geometry, channel state) → verdict
  channel      the stateful channel: queues, budgets, latency, faults, counters
  process      the thin process shell;  bench: the emulator's throughput
"""
