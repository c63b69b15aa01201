"""The foundation every component and tool stands on: nothing here imports above it.

wire            every message schema and key expression of a run
scenario        TOML scenarios as frozen typed objects; `agent_view` (what a robot may know)
agent_params, world_params, radio_params
                the `[agent]`, `[world]` and `[radio]` sections: every gain and constant
schema          the typed loader behind scenario;  errors: what a user can fix
geometry        vectorised plane geometry (walls, line of sight, rays)
bus             Zenoh sessions, publishers, liveliness;  outbox: sequenced sending
credentials     per-run users and passwords, secrets through inherited pipes
faults          the `[[faults]]` schedule and the shape of a fault's event
mcap_schemas    the log's channel schemas
shell           the flags every process of a run takes;  shutdown: signals, terminate
"""
