"""What runs, records and studies the components (above them; only `swarmbed.cli` is higher).

launcher        `swarmbed run`: the run's processes, locally, in containers or on a Swarm
router          the run's Zenoh router and its access-control list
recorder        the MCAP log;  mcap_read: reading it;  summary: summary.json
faults          `swarmbed fault`, and the process faults either backend carries out
rundir          the run folder;  cli_types: the command line's value checks
inprocess       the same pure cores stepped in one process (the baseline, tests)
replay          Rerun recordings;  webview: the browser viewer
report          metrics and plots;  paper_metrics, coverage
bench           the scaling benchmark;  floorplan, floor_sweep: generated floors
deploy          container image, compose files, Kubernetes and Swarm (a package)
"""
