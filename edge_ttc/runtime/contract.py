"""The model file contract (docs/design.md §9.2): what an ONNX model promises about its input.

``model.onnx`` carries a JSON document under the ``metadata_props`` key ``edge_ttc.contract``:
the profile name, every filterbank parameter, the sensor geometry, the bin edges, the input
tensor's name, shape, dtype and layout, the output names, and provenance (dataset hash,
checkpoint sha256, exporter and opset). The runtime refuses a model whose contract does not
match the profile it is asked to run, naming the first mismatch.
"""

from __future__ import annotations

import json
import math
from typing import Any

from edge_ttc.bins import R_EDGES_M, THETA_EDGES_DEG
from edge_ttc.errors import EdgeTTCError

CONTRACT_KEY = "edge_ttc.contract"
CONTRACT_VERSION = 1
OUTPUT_NAMES = ("tau", "p_r", "p_theta")
LAYOUTS = ("patch4", "chw")
# What must agree between a model and the profile that runs it; provenance may differ.
CHECKED = ("profile", "sensor", "filterbank", "bins")
REQUIRED = (*CHECKED, "contract_version", "input", "outputs")


class ModelContractError(EdgeTTCError):
    """A model file is unreadable, has no contract, or its contract does not fit the profile."""


def _finite(edges) -> list:
    """JSON has no infinity: the open last R edge is written as null."""
    return [None if math.isinf(e) else e for e in edges]


def input_shape(profile, layout: str, batch: int | str = 1) -> list:
    c, h, w = profile.filterbank.shape
    if layout == "patch4":
        return [batch, h // 4, w // 4, 4, c, 4]  # filterbank.quantise.chw_to_patch4
    if layout == "chw":
        return [batch, c, h, w]
    raise ModelContractError(f"unknown input layout {layout!r}; known: {list(LAYOUTS)}")


def profile_part(profile) -> dict[str, Any]:
    """The parts of a profile a model depends on, in contract form."""
    d = profile.to_dict()
    return {
        "profile": profile.name,
        "sensor": d["sensor"],
        "filterbank": d["filterbank"],
        "bins": {"r_edges_m": _finite(R_EDGES_M), "theta_edges_deg": list(THETA_EDGES_DEG)},
    }


def make_contract(profile, layout: str, batch: int | str, **provenance: Any) -> dict[str, Any]:
    return {
        "contract_version": CONTRACT_VERSION,
        **profile_part(profile),
        "input": {"name": "x", "dtype": "uint8", "layout": layout,
                  "shape": input_shape(profile, layout, batch)},
        "outputs": {"names": list(OUTPUT_NAMES), "tau": "seconds", "p_r": "softmax over R bins",
                    "p_theta": "softmax over theta bins"},
        **provenance,
    }


def _first_difference(a: Any, b: Any, where: str) -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a:
                return f"{where}.{key} is missing from the model"
            if key not in b:
                return f"{where}.{key} is in the model but not in the profile"
            diff = _first_difference(a[key], b[key], f"{where}.{key}")
            if diff:
                return diff
        return None
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            diff = _first_difference(x, y, f"{where}[{i}]")
            if diff:
                return diff
        return None
    if isinstance(a, int | float) and isinstance(b, int | float) and not isinstance(a, bool):
        return None if math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0) else (
            f"{where} is {a} in the model but {b} in the profile")
    return None if a == b else f"{where} is {a!r} in the model but {b!r} in the profile"


def check_contract(contract: dict[str, Any], profile, source: str = "model") -> None:
    """Raise ModelContractError naming the first way ``contract`` does not fit ``profile``."""
    for key in REQUIRED:
        if key not in contract:
            raise ModelContractError(f"{source}: contract has no {key!r} entry")
    if contract["contract_version"] != CONTRACT_VERSION:
        raise ModelContractError(f"{source}: contract version {contract['contract_version']} "
                                 f"is not {CONTRACT_VERSION}")
    expect = expected_part(contract, profile)
    for key in CHECKED:
        diff = _first_difference(contract[key], expect[key], key)
        if diff:
            raise ModelContractError(f"{source}: does not match profile {profile.name!r}: {diff}")
    layout = contract["input"].get("layout")
    shape = contract["input"].get("shape", [])
    want = input_shape(profile, layout)
    if len(shape) != len(want) or shape[1:] != want[1:]:
        raise ModelContractError(f"{source}: input shape {shape} does not fit the profile's "
                                 f"{layout} tensor {want}")


def expected_part(model_part: dict[str, Any], profile) -> dict[str, Any]:
    """What ``profile`` requires of a model whose contract (or ``profile_part``) is
    ``model_part``: its own part, or for a derived profile the part with the camera geometry
    taken from the model's side."""
    expect = profile_part(profile)
    derived = getattr(profile, "derived", None)
    if derived is not None and derived.from_profile:
        expect = _derived_expectation(model_part, expect, derived.from_profile)
    return expect


def _derived_expectation(contract: dict[str, Any], expect: dict[str, Any],
                         from_profile: str) -> dict[str, Any]:
    """What a profile derived for another camera (``edge-ttc profile derive``) must share with
    the model: everything but the sensor, the downscale and the crop's offset, which put the
    new camera's view at the trained angular scale."""
    out = dict(expect, profile=from_profile)
    have_fb, want_fb = contract.get("filterbank"), dict(expect["filterbank"])
    if isinstance(contract.get("sensor"), dict):
        out["sensor"] = contract["sensor"]
    if isinstance(have_fb, dict) and isinstance(have_fb.get("crop"), list) \
            and len(have_fb["crop"]) == 4:
        want_fb["downscale"] = have_fb.get("downscale")
        want_fb["crop"] = [*have_fb["crop"][:2], *list(want_fb["crop"])[2:]]
    out["filterbank"] = want_fb
    return out


def parse_contract(text: str | None, source: str) -> dict[str, Any]:
    if text is None:
        raise ModelContractError(f"{source}: no {CONTRACT_KEY!r} metadata: not an edge-ttc model")
    try:
        contract = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelContractError(f"{source}: contract metadata is not valid JSON ({exc})") from None
    if not isinstance(contract, dict):
        raise ModelContractError(f"{source}: contract metadata is not a JSON object")
    return contract
