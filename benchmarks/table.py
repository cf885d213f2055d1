"""Printing benchmark rows: measured value, the paper's (or a baseline), and their ratio."""

from __future__ import annotations


def header(title: str):
    print(f"\n{title}")
    print(f"  {'measure':<52} {'here':>14} {'reference':>16} {'ratio':>8}")


def _number(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.3g}"


def row(name: str, value: float, unit: str = "", reference: float | None = None, ref_label: str = "",
        higher_is_better: bool = True, fmt: str | None = None):
    here = (fmt.format(value) if fmt else _number(value)) + (f" {unit}" if unit else "")
    if reference is None:
        print(f"  {name:<52} {here:>14} {ref_label:>16} {'':>8}")
        return
    ratio = value / reference if higher_is_better else reference / value
    ref = ref_label or _number(reference)
    print(f"  {name:<52} {here:>14} {ref:>16} {ratio:7.1f}x")
