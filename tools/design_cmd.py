"""``platoon design``: solve or certify one gain from the command line."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from rich.table import Table

from agents.lmi import GainResult, design_from_spec
from protocol.constants import DEFAULT_LMI_MARGIN
from protocol.errors import DesignParameterError
from tools.console import wide_console

__all__ = ["print_design", "run_design"]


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
    """Run the design or verification the flags ask for.

    The flags form a design spec exactly like a scenario's ``design`` table, so the CLI
    and scenario files accept and reject the same parameter sets
    (:func:`agents.lmi.design_from_spec`).
    """
    if K is not None and method is not None:
        raise DesignParameterError("give either --method or --verify-gain, not both")
    if K is None and method is None:
        raise DesignParameterError("give --method decay|input-bound|noise, or --verify-gain KP,KV")
    if K is not None and alpha is None:
        raise DesignParameterError("--verify-gain needs --alpha (the LMIs to verify contain it)")
    if delta_e is not None and b is None:
        raise DesignParameterError(
            "--delta-e needs --b (it feeds the noise bound of the noise LMI)"
        )
    spec = SimpleNamespace(
        method="gain" if K is not None else method,
        K=K,
        alpha=alpha,
        eta=eta,
        mu1=mu1,
        mu2=mu2,
        b=b,
        margin=DEFAULT_LMI_MARGIN if margin is None else margin,
    )
    return design_from_spec(spec, delta_e=delta_e)


def print_design(data: dict[str, Any]) -> None:
    """Print K, P and the certificate of a design as tables."""
    console = wide_console()
    cert = data["certificate"]
    console.print(f"[bold]method[/]: {data['method']}   [bold]certified[/]: {cert['certified']}")
    for name in ("K", "P"):
        table = Table(title=name, show_header=False)
        for row in data[name]:
            table.add_row(*("—" if x is None else f"{x: .6g}" for x in row))
        console.print(table)
    table = Table(title="certificate", show_header=False)
    for key, value in cert.items():
        if key == "lmi_margins":
            value = ", ".join(f"{k}={v:.3g}" for k, v in value.items())
        elif key == "closed_loop_eigenvalues":
            value = ", ".join(f"{re:.4g}{im:+.4g}j" for re, im in value)
        table.add_row(key, str(value))
    console.print(table)
