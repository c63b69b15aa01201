"""Generated files checked against their schemas: Kubernetes objects against the vendored
strict v1.31 schemas, compose files against the Compose Specification (docker-compose 1.29's
copy). The schemas are package data (data/schemas/); jsonschema is the `deploy` extra.
"""

from __future__ import annotations

from functools import cache

from swarmbed.tools.deploy import files
from swarmbed.tools.deploy.host import DeployError

try:
    import jsonschema
except ImportError:  # the error says the fix; `deploy compose` and `up` do not need it
    raise DeployError(
        "checking manifests against their schemas needs jsonschema: pip install 'swarmbed[deploy]'"
    ) from None

K8S_SCHEMAS = ("schemas", "k8s-v1.31")


@cache
def _validator(*parts: str, draft4: bool = False):
    schema = files.load_json(*parts)
    # docker-compose validates with draft 4 (its schema's $schema names a draft it does not follow)
    cls = jsonschema.Draft4Validator if draft4 else jsonschema.validators.validator_for(schema)
    return cls(schema)


def _errors(validator, doc: dict) -> list[str]:
    return [f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}" for e in validator.iter_errors(doc)]


def validate_k8s(doc: dict) -> list[str]:
    """Schema errors of one Kubernetes object (empty: valid), against the vendored v1.31 schemas."""
    kind = doc.get("kind")
    name = f"{str(kind).lower()}.json"
    if not files.data(*K8S_SCHEMAS, name).is_file():
        return [
            f"kind {kind!r} has no vendored schema in swarmbed/tools/deploy/data/schemas/k8s-v1.31/ "
            "(add it to data/schemas/vendor_k8s.py)"
        ]
    return _errors(_validator(*K8S_SCHEMAS, name), doc)


def validate_compose(doc: dict) -> list[str]:
    """Schema errors of a compose file against the Compose Specification."""
    return _errors(_validator("schemas", "compose-spec.json", draft4=True), doc)
