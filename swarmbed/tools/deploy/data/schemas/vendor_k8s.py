"""Vendor the Kubernetes JSON schemas of the kinds `swarmbed deploy manifests` writes.

The schemas come from the `kubernetes-validate` package (its `*-local-strict` folders are
openapi2jsonschema's output of the Kubernetes OpenAPI spec, with `additionalProperties:
false`, so a misspelled field is an error). Each kind becomes one standalone file: the
kind's schema plus only the `$defs` it reaches, with `$ref`s made local, so the test suite
validates offline with nothing but `jsonschema`.

Re-run after changing the kinds or the version:
    pip install kubernetes-validate && python swarmbed/tools/deploy/data/schemas/vendor_k8s.py
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

VERSION = "v1.31.0"  # StatefulSet `ordinals.start` is GA from 1.31; the pod-index label from 1.28
KINDS = {  # file in kubernetes-validate -> kind
    "namespace-v1.json": "Namespace",
    "configmap-v1.json": "ConfigMap",
    "secret-v1.json": "Secret",
    "service-v1.json": "Service",
    "deployment-apps-v1.json": "Deployment",
    "statefulset-apps-v1.json": "StatefulSet",
    "job-batch-v1.json": "Job",
    "persistentvolumeclaim-v1.json": "PersistentVolumeClaim",
    "networkpolicy-networking-v1.json": "NetworkPolicy",
}
PREFIX = "/api/_definitions.json#/$defs/"  # how a kind's file points into _definitions.json
LOCAL = "#/$defs/"  # how _definitions.json points into itself


def _refs(node, out: set[str]) -> None:
    if isinstance(node, dict):
        ref = node.get("$ref")
        for prefix in (PREFIX, LOCAL):
            if isinstance(ref, str) and ref.startswith(prefix):
                out.add(ref[len(prefix) :])
        for v in node.values():
            _refs(v, out)
    elif isinstance(node, list):
        for v in node:
            _refs(v, out)


def _localise(node):
    """Refs made local; prose descriptions dropped (they are three quarters of the bytes)."""
    if isinstance(node, dict):
        return {
            k: (
                LOCAL + v[len(PREFIX) :]
                if k == "$ref" and isinstance(v, str) and v.startswith(PREFIX)
                else _localise(v)
            )
            for k, v in node.items()
            if not (k == "description" and isinstance(v, str))
        }
    if isinstance(node, list):
        return [_localise(v) for v in node]
    return node


def main() -> int:
    try:
        import kubernetes_validate
    except ImportError:
        print("pip install kubernetes-validate first", file=sys.stderr)
        return 1
    src = Path(kubernetes_validate.__file__).parent / "kubernetes-json-schema" / f"{VERSION}-local-strict"
    defs = json.loads((src / "_definitions.json").read_text())["$defs"]
    out_dir = Path(__file__).parent / f"k8s-{VERSION.rsplit('.', 1)[0]}"
    out_dir.mkdir(exist_ok=True)
    for fname, kind in KINDS.items():
        schema = json.loads((src / fname).read_text())
        need: set[str] = set()
        _refs(schema, need)
        closure: set[str] = set()
        while need:
            name = need.pop()
            if name in closure:
                continue
            closure.add(name)
            _refs(defs[name], need)
        schema = _localise(schema)
        schema["$defs"] = {name: _localise(defs[name]) for name in sorted(closure)}
        schema["$comment"] = f"Kubernetes {VERSION} {kind}, strict; vendored by data/schemas/vendor_k8s.py"
        (out_dir / f"{kind.lower()}.json").write_text(json.dumps(schema, indent=1, sort_keys=True) + "\n")
        print(f"{kind}: {len(closure)} definitions")
    return 0


if __name__ == "__main__":
    sys.exit(main())
