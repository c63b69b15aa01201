"""`swarmbed deploy manifests`: one run on a Kubernetes cluster of several hosts (zones).

The robots are split into zones, one per host: a router per zone, the routers meshed, each
zone's robots a StatefulSet whose pod index is the robot id, the servers (world, radio,
recorder) a Job in zone 0. Every object is validated against the vendored schemas before
it is written; the credentials go into their own file, secrets.yaml.
"""

from __future__ import annotations

from pathlib import Path

from swarmbed.core.scenario import Scenario
from swarmbed.tools import rundir
from swarmbed.tools.deploy import files
from swarmbed.tools.deploy.host import DeployError, image_tag, version
from swarmbed.tools.deploy.layout import ROUTER_PORT, router_name, zones_of
from swarmbed.tools.deploy.validate import validate_k8s
from swarmbed.tools.rundir import RunDir


def _contiguous(ids: list[int]) -> list[list[int]]:
    runs: list[list[int]] = []
    for k in ids:
        if runs and k == runs[-1][-1] + 1:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


def k8s_manifests(
    scenario: Scenario,
    rd: RunDir,
    *,
    image: str | None = None,
    zones: int = 1,
    namespace: str = "swarmbed",
    storage_class: str | None = None,
    zone_label: str = "swarmbed.io/zone",
) -> tuple[list[dict], list[dict]]:
    """(workloads, secrets): the run on a cluster, one zone per host, as Kubernetes objects.

    Zone z's router runs on the nodes labelled `swarmbed.io/zone=z`; its robots too, so
    their traffic stays on the host until it crosses the router mesh. Zone 0 also runs the
    servers (world, radio, recorder) as one Job sharing the run volume.
    """
    image = image or image_tag()
    run = rd.run
    conf = "/etc/swarmbed"
    common_labels = {"app.kubernetes.io/part-of": "swarmbed", "swarmbed.io/run": run}
    security = {
        "runAsNonRoot": True,
        "runAsUser": 10001,
        "runAsGroup": 10001,
        "readOnlyRootFilesystem": True,
        "allowPrivilegeEscalation": False,
        "capabilities": {"drop": ["ALL"]},
    }
    env = [
        {"name": "HOME", "value": "/tmp"},
        {"name": "PYTHONUNBUFFERED", "value": "1"},
        {"name": "RUST_LOG", "value": "error"},
    ]

    def meta(name: str, **labels: str) -> dict:
        return {"name": name, "namespace": namespace, "labels": {**common_labels, **labels}}

    def container(name: str, args: list[str], mounts: list[dict], **extra) -> dict:
        return {
            "name": name,
            "image": image,
            "args": args,
            "env": env + extra.pop("env", []),
            "securityContext": security,
            "volumeMounts": [{"name": "tmp", "mountPath": "/tmp"}, *mounts],
            "resources": {"requests": {"cpu": "50m", "memory": "96Mi"}},
            **extra,
        }

    def scenario_volume() -> dict:
        return {"name": "scenario", "configMap": {"name": "scenario"}}

    # 0440 + fsGroup: readable by the pod's group (uid 10001 is not the files' owner), no one else
    def secret_volume(secret: str) -> dict:
        return {"name": "secret", "secret": {"secretName": secret, "defaultMode": 0o440}}

    tmp = {"name": "tmp", "emptyDir": {}}
    scn_mount = {"name": "scenario", "mountPath": conf, "readOnly": True}
    secret_mount = {"name": "secret", "mountPath": f"{conf}/secrets", "readOnly": True}

    def client_args(argv: list[str], zone: int, user: str) -> list[str]:
        return argv + [
            "--scenario",
            f"{conf}/scenario.toml",
            "--run",
            run,
            "--connect",
            f"tcp/{router_name(zone)}:{ROUTER_PORT}",
            "--secret",
            f"{conf}/secrets/{user}.json",
        ]

    def node_selector(zone: int) -> dict:
        return {zone_label: str(zone)}

    docs: list[dict] = [
        {"apiVersion": "v1", "kind": "Namespace", "metadata": {"name": namespace, "labels": common_labels}},
        {
            "apiVersion": "v1",
            "kind": "ConfigMap",
            "metadata": meta("scenario"),
            "data": {"scenario.toml": rd.scenario.read_text(), "run.json": (rd.path / "run.json").read_text()},
        },
        # only routers accept connections, and only on the Zenoh port: the compose file's internal network
        {
            "apiVersion": "networking.k8s.io/v1",
            "kind": "NetworkPolicy",
            "metadata": meta("only-routers-listen"),
            "spec": {"podSelector": {}, "policyTypes": ["Ingress"], "ingress": []},
        },
        {
            "apiVersion": "networking.k8s.io/v1",
            "kind": "NetworkPolicy",
            "metadata": meta("routers-listen"),
            "spec": {
                "podSelector": {"matchLabels": {"swarmbed.io/role": "router"}},
                "policyTypes": ["Ingress"],
                "ingress": [{"from": [{"podSelector": {}}], "ports": [{"protocol": "TCP", "port": ROUTER_PORT}]}],
            },
        },
    ]
    secrets: list[dict] = [
        {
            "apiVersion": "v1",
            "kind": "Secret",
            "type": "Opaque",
            "metadata": meta("router-credentials"),
            "stringData": {"credentials.json": rd.credentials.read_text()},
        },
    ]
    for user in ("world", "radio", "recorder"):
        secrets.append(
            {
                "apiVersion": "v1",
                "kind": "Secret",
                "type": "Opaque",
                "metadata": meta(user),
                "stringData": {f"{user}.json": rd.secret(user).read_text()},
            }
        )

    for z in range(zones):
        name = router_name(z)
        labels = {"swarmbed.io/role": "router", "swarmbed.io/zone": str(z)}
        args = [
            "router",
            "--scenario",
            f"{conf}/scenario.toml",
            "--run",
            run,
            "--credentials",
            "/var/run/swarmbed/credentials.json",
            "--listen",
            f"tcp/0.0.0.0:{ROUTER_PORT}",
            "--index",
            str(z),
        ]
        for other in range(z):
            args += ["--connect", f"tcp/{router_name(other)}:{ROUTER_PORT}"]
        pod = {
            "metadata": {"labels": {**common_labels, **labels}},
            "spec": {
                "nodeSelector": node_selector(z),
                "containers": [
                    container(
                        "router",
                        args,
                        # the router writes its user dictionary beside credentials.json: an in-memory
                        # folder with the secret file mounted into it
                        [
                            scn_mount,
                            {"name": "router-state", "mountPath": "/var/run/swarmbed"},
                            {
                                "name": "credentials",
                                "mountPath": "/var/run/swarmbed/credentials.json",
                                "subPath": "credentials.json",
                                "readOnly": True,
                            },
                        ],
                        ports=[{"name": "zenoh", "containerPort": ROUTER_PORT, "protocol": "TCP"}],
                        readinessProbe={"tcpSocket": {"port": ROUTER_PORT}, "periodSeconds": 1},
                    )
                ],
                "volumes": [
                    tmp,
                    scenario_volume(),
                    {"name": "router-state", "emptyDir": {"medium": "Memory"}},
                    {"name": "credentials", "secret": {"secretName": "router-credentials", "defaultMode": 0o440}},
                ],
                "securityContext": {"fsGroup": 10001},
            },
        }
        docs.append(
            {
                "apiVersion": "apps/v1",
                "kind": "Deployment",
                "metadata": meta(name, **labels),
                "spec": {"replicas": 1, "selector": {"matchLabels": labels}, "template": pod},
            }
        )
        docs.append(
            {
                "apiVersion": "v1",
                "kind": "Service",
                "metadata": meta(name, **labels),
                "spec": {
                    "selector": labels,
                    "ports": [{"name": "zenoh", "port": ROUTER_PORT, "targetPort": ROUTER_PORT, "protocol": "TCP"}],
                },
            }
        )

    for z, ids in enumerate(zones_of(scenario.robot_ids, zones)):
        for block in _contiguous(ids):
            set_name = f"robots-z{z}" if block == ids else f"robots-z{z}-from-{block[0]}"
            labels = {"swarmbed.io/role": "robot", "swarmbed.io/zone": str(z), "swarmbed.io/set": set_name}
            # a pod sees the secrets of its own set only (a StatefulSet's pods share one template)
            secrets.append(
                {
                    "apiVersion": "v1",
                    "kind": "Secret",
                    "type": "Opaque",
                    "metadata": meta(set_name),
                    "stringData": {f"robot-{k}.json": rd.secret(f"robot-{k}").read_text() for k in block},
                }
            )
            robot_env = [
                {
                    "name": "ROBOT_ID",
                    "valueFrom": {"fieldRef": {"fieldPath": "metadata.labels['apps.kubernetes.io/pod-index']"}},
                }
            ]
            args = ["agent", "--id", "$(ROBOT_ID)"] + client_args([], z, "robot-$(ROBOT_ID)")
            pod = {
                "metadata": {"labels": {**common_labels, **labels}},
                "spec": {
                    "nodeSelector": node_selector(z),
                    "containers": [container("agent", args, [scn_mount, secret_mount], env=robot_env)],
                    "volumes": [tmp, scenario_volume(), secret_volume(set_name)],
                    "securityContext": {"fsGroup": 10001},
                    "terminationGracePeriodSeconds": 5,
                },
            }
            docs.append(
                {
                    "apiVersion": "v1",
                    "kind": "Service",
                    "metadata": meta(set_name, **labels),
                    "spec": {"clusterIP": "None", "selector": labels},
                }
            )
            docs.append(
                {
                    "apiVersion": "apps/v1",
                    "kind": "StatefulSet",
                    "metadata": meta(set_name, **labels),
                    "spec": {
                        "serviceName": set_name,
                        "replicas": len(block),
                        "ordinals": {"start": block[0]},  # pod index = robot id
                        "podManagementPolicy": "Parallel",
                        "selector": {"matchLabels": labels},
                        "template": pod,
                    },
                }
            )

    pvc_spec: dict = {"accessModes": ["ReadWriteOnce"], "resources": {"requests": {"storage": "2Gi"}}}
    if storage_class:
        pvc_spec["storageClassName"] = storage_class
    docs.append({"apiVersion": "v1", "kind": "PersistentVolumeClaim", "metadata": meta("run"), "spec": pvc_spec})
    run_mount = {"name": "run", "mountPath": "/run"}
    servers = [
        container(
            "recorder",
            client_args(["record"], 0, "recorder") + ["--out", "/run"],
            [scn_mount, run_mount, {"name": "recorder", "mountPath": f"{conf}/secrets", "readOnly": True}],
        ),
        container(
            "radio",
            client_args(["radio"], 0, "radio") + ["--out", "/run"],
            [scn_mount, run_mount, {"name": "radio", "mountPath": f"{conf}/secrets", "readOnly": True}],
        ),
        container(
            "world",
            client_args(["world"], 0, "world") + ["--out", "/run"],
            [scn_mount, run_mount, {"name": "world", "mountPath": f"{conf}/secrets", "readOnly": True}],
        ),
    ]
    labels = {"swarmbed.io/role": "servers", "swarmbed.io/zone": "0"}
    docs.append(
        {
            "apiVersion": "batch/v1",
            "kind": "Job",
            "metadata": meta("servers", **labels),
            "spec": {
                "backoffLimit": 0,
                "template": {
                    "metadata": {"labels": {**common_labels, **labels}},
                    "spec": {
                        "restartPolicy": "Never",
                        "nodeSelector": node_selector(0),
                        "containers": servers,
                        "volumes": [
                            tmp,
                            scenario_volume(),
                            {"name": "run", "persistentVolumeClaim": {"claimName": "run"}},
                        ]
                        + [
                            {"name": u, "secret": {"secretName": u, "defaultMode": 0o440}}
                            for u in ("world", "radio", "recorder")
                        ],
                        "securityContext": {"fsGroup": 10001},
                    },
                },
            },
        }
    )
    return docs, secrets


def write_manifests(scenario: Scenario, out_dir: str | Path, *, run_name: str | None = None, **kw) -> list[Path]:
    """OUT/run/ (the run folder), OUT/swarmbed.yaml (workloads) and OUT/secrets.yaml (credentials)."""
    out = Path(out_dir)
    rd = rundir.prepare(scenario, out / "run", run_name)
    docs, secrets = k8s_manifests(scenario, rd, **kw)
    for d in docs + secrets:
        errors = validate_k8s(d)
        if errors:
            raise DeployError(f"generated {d['kind']} {d['metadata']['name']} is invalid: {errors[0]}")
    head = (
        f"# swarmbed {version()}: run {rd.run} of {scenario.name!r}, {len(scenario.robot_ids)} robots in "
        f"{kw.get('zones', 1)} zone(s)\n# kubectl apply -f secrets.yaml -f swarmbed.yaml\n"
    )
    work = out / "swarmbed.yaml"
    work.write_text(head + files.dump_yaml(docs))
    sec = out / "secrets.yaml"
    sec.write_text("# the run's credentials: keep this file out of version control\n" + files.dump_yaml(secrets))
    sec.chmod(0o600)
    return [work, sec]
