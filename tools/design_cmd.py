"""``platoon design``: solve or certify one gain from the command line."""

from __future__ import annotations

from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from agents.lmi import GainResult, design_decay, design_input_bound, design_noise, verify_gain
from protocol.constants import DEFAULT_LMI_MARGIN
from protocol.errors import DesignError

__all__ = ["print_design", "run_design"]


def _need(method: str, **params: float | None) -> None:
    missing = [name for name, value in params.items() if value is None]
    if missing:
        raise DesignError(
            f"--method {method} needs " + ", ".join(f"--{m.replace('_', '-')}" for m in missing)
        )


def run_design(
    *,
    method: str | None,
    K: list[list[float]] | None,
    alpha: float | None,
    eta: float | None,
    mu1: float | None,
    mu2: float | None,
    b: float | None,
    delta_e: float | None,
    margin: float | None,
) -> GainResult:
    """Dispatch to the design or verification the flags ask for."""
    m = DEFAULT_LMI_MARGIN if margin is None else margin
    if K is not None:
        if method is not None:
            raise DesignError("give either --method or --verify-gain, not both")
        _need("gain verification", alpha=alpha)
        box = (eta, mu1, mu2)
        if any(v is not None for v in box) and any(v is None for v in box):
            raise DesignError("--eta, --mu1 and --mu2 go together")
        return verify_gain(
            np.array(K), alpha=alpha, eta=eta, mu1=mu1, mu2=mu2, b=b, delta_e=delta_e, margin=m
        )
    if method is None:
        raise DesignError("give --method decay|input-bound|noise, or --verify-gain KP,KV")
    if method == "decay":
        _need(method, alpha=alpha)
        return design_decay(alpha, margin=m)  # type: ignore[arg-type]
    if method == "input-bound":
        _need(method, alpha=alpha, eta=eta, mu1=mu1, mu2=mu2)
        return design_input_bound(alpha, eta, mu1, mu2, margin=m)  # type: ignore[arg-type]
    _need(method, alpha=alpha, b=b)
    return design_noise(alpha, b, delta_e=delta_e, margin=m)  # type: ignore[arg-type]


def print_design(data: dict[str, Any]) -> None:
    """Print K, P and the certificate of a design as tables."""
    console = Console()
    cert = data["certificate"]
    console.print(f"[bold]method[/]: {data['method']}   [bold]certified[/]: {cert['certified']}")
    for name in ("K", "P"):
        table = Table(title=name, show_header=False)
        for row in data[name]:
            table.add_row(*(f"{x: .6g}" for x in row))
        console.print(table)
    table = Table(title="certificate", show_header=False)
    for key, value in cert.items():
        if key == "lmi_margins":
            value = ", ".join(f"{k}={v:.3g}" for k, v in value.items())
        elif key == "closed_loop_eigenvalues":
            value = ", ".join(f"{re:.4g}{im:+.4g}j" for re, im in value)
        table.add_row(key, str(value))
    console.print(table)
