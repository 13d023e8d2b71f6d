"""Helpers shared by the peer-comparison scripts (gp_compare.py, prefgp_compare.py,
icp_compare.py): the CPU seconds of finished child processes, a range of measurements as one
table cell, and the reference/ours ratios of the same rounds as one cell."""

import resource


def child_cpu():
    """User + system CPU seconds of this process's waited-for children so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def span(values, fmt):
    """`lo–hi` of the values, formatted by fmt; one value when both ends format alike."""
    lo, hi = min(values), max(values)
    a, b = fmt(lo), fmt(hi)
    return a if a == b else f"{a}–{b}"


def ratio_cell(ref, ours):
    """`lo–hi× (lo–hi×)`: reference / ours wall-clock times ("fit") of the same rounds, then
    the same for the CPU times ("cpu")."""
    wall = [a["fit"] / b["fit"] for a, b in zip(ref, ours)]
    cpu = [a["cpu"] / b["cpu"] for a, b in zip(ref, ours)]
    return f"{span(wall, lambda v: f'{v:.1f}×')} ({span(cpu, lambda v: f'{v:.1f}×')})"
