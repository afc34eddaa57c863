"""The baselines by name: which exist, which predict chunks, which start from a BYOL encoder,
how a model is built from its config and wrapped as a `Policy`.

Free of torch at import (the models are imported when used), so that ``alohakit train``
and ``alohakit eval`` check ``--policy`` and the inference mode before the heavy imports.
"""

from __future__ import annotations

import importlib
from typing import Any

from alohakit.policies.baselines.configs import BUILDERS, BaselineConfig

#: The trainable baselines (``alohakit train --policy NAME``); "byol" is a stage, not a policy.
BASELINES = ("convmlp", "vinn", "bet", "rt1")
#: Baselines whose image encoder is the ResNet18 of a BYOL stage trained first.
BYOL_STAGE = ("vinn", "bet")
#: Baselines that predict chunks of actions (chunk_size; temporal ensembling applies).
CHUNKED = ("convmlp", "vinn")

_POLICIES = {
    "convmlp": "alohakit.policies.baselines.convmlp:ConvMLPPolicy",
    "vinn": "alohakit.policies.baselines.vinn:VINNPolicy",
    "bet": "alohakit.policies.baselines.bet:BeTPolicy",
    "rt1": "alohakit.policies.baselines.rt1:RT1Policy",
}


def _attribute(spec: str) -> Any:
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def build_baseline(name: str, cfg: BaselineConfig) -> Any:
    """The untrained model of baseline (or stage) `name` for `cfg`."""
    return _attribute(BUILDERS[name])(cfg)


def data_sized(name: str) -> tuple[str, ...]:
    """State-dict tensors whose size comes from the training data (VINN's memory), for loading."""
    if name != "vinn":
        return ()
    from alohakit.policies.baselines.vinn import MEMORY

    return MEMORY


def check_inference_mode(name: str, temporal_ensemble_m: float | None, query_every: int | None) -> None:
    """Refuse ensembling or a query interval for a policy that predicts one action per step.

    Raises:
        ValueError: naming the option and the policy.
    """
    if name in CHUNKED or name == "act":
        return
    for option, value in (("--temporal-ensemble", temporal_ensemble_m), ("--query-every", query_every)):
        if value is not None:
            raise ValueError(f"{option} needs a policy that predicts action chunks; {name} predicts one action "
                             f"per step from its observation history (chunked: act, {', '.join(CHUNKED)})")


def baseline_policy(name: str, model: Any, cfg: BaselineConfig, stats: dict[str, Any],
                    temporal_ensemble_m: float | None = None, query_every: int | None = None,
                    device: str = "cpu", precision: str = "fp32") -> Any:
    """The `Policy` of a trained baseline model (chunked ones take the ACT inference options;
    the baselines run in fp32)."""
    check_inference_mode(name, temporal_ensemble_m, query_every)
    if precision != "fp32":
        raise ValueError(f"--precision {precision}: the {name} baseline runs in fp32 (bf16 inference is ACT's)")
    policy_class = _attribute(_POLICIES[name])
    if name in CHUNKED:
        return policy_class(model, cfg, stats, temporal_ensemble_m=temporal_ensemble_m, query_every=query_every,
                            device=device)
    return policy_class(model, cfg, stats, device=device)
