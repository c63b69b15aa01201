"""swarmbed: a distributed, agent-per-process emulation testbed for swarms of indoor flying robots.

The robots are those of Stirling, Roberts, Zufferey and Floreano, "Indoor navigation with
a swarm of flying robots" (ICRA 2012): quadrotors with no maps and no positioning, that
fly by relative range-and-bearing infrared sensing against robots perched on the
ceiling as beacons. Each robot runs as its own OS process (`swarmbed.agent`) and knows
only its own sensor frames and the radio packets it may hear; a world server
(`swarmbed.world`) holds the only ground truth; a radio emulator (`swarmbed.radio`)
decides who hears what. They talk over Eclipse Zenoh through one router whose
access-control list lets each robot see only its own topics.

Four layers, each importing only those below it (`make check` enforces it with
import-linter, contracts in pyproject.toml; docs/architecture.md, Layout):

  cli       the `swarmbed` command line: one verb per module, loaded when called
  tools     what runs, records and studies the components: launcher, router, recorder,
            faults, inprocess, replay, report, bench, floors, deploy
  agent | world | radio
            the three components, each a pure core and a thin process shell;
            none imports another
  core      what they share: wire (every message and key), scenario and the
            parameters of each component, geometry, bus (Zenoh), credentials,
            the fault schedule, the MCAP schemas
"""

__version__ = "0.1.0"
