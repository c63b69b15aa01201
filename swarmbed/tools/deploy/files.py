"""What `swarmbed deploy` ships and writes: its data files and YAML documents.

The Dockerfile, the Kubernetes example and the vendored schemas are package data of
`swarmbed.tools.deploy` (its `data/` folder), read through `importlib.resources`, so the
steps work the same from a checkout and from an installed wheel.
"""

from __future__ import annotations

import json
from importlib import resources
from importlib.resources.abc import Traversable

import yaml

DATA = resources.files("swarmbed.tools.deploy") / "data"


def data(*parts: str) -> Traversable:
    """A file of the package's data/ folder: data("schemas", "k8s-v1.31", "job.json")."""
    return DATA.joinpath(*parts)


def load_json(*parts: str) -> dict:
    return json.loads(data(*parts).read_text())


def load_yaml(text: str):
    return yaml.safe_load(text)


def dump_yaml(docs: list[dict]) -> str:
    """YAML documents, multi-line strings (the scenario, secrets) as readable `|` blocks."""

    class Dumper(yaml.SafeDumper):
        pass

    def text(dumper, value: str):
        style = "|" if "\n" in value else None
        return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)

    Dumper.add_representer(str, text)
    return yaml.dump_all(docs, Dumper=Dumper, sort_keys=False, width=200)
