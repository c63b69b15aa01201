"""`swarmbed deploy`: the same run in containers, from one image.

  image        `deploy image`: the image of every process, built here from Debian packages
               and cached wheels, from a checkout or an installed wheel (`--with DIR`: a
               controller folder baked in)
  compose      `deploy compose` / `up`, `run --backend docker`: one machine, a compose file
  stack        `deploy stack`, `run --backend swarm`: several hosts on Docker Swarm mode
  kubernetes   `deploy manifests`: several hosts on a Kubernetes cluster
  containers   the robots' containers found and acted on (kill, pause, restart)
  faults       ContainerFaults: the scheduled and live process faults on containers
  layout       zones, router names, private files, controller folders: shared by the three
  validate     the generated files against their schemas (jsonschema: the `deploy` extra)
  files        the package data (data/: Dockerfile, k8s example, schemas) and YAML
  host         errors, messages and host commands;  cli: the command line

Every file it generates comes from the same `Scenario` object as the local launcher's
processes. docs/deploy.md is the user's page.
"""
