"""The difference and mean stencils both schemes share (`jgran.core.model`, `jgran.core.upwind`): one
place each, below both, so that neither scheme imports the other's module for them.

Divisions by a spacing are multiplications by its reciprocal: a float64 divide costs several
multiplies on the CPU, and XLA keeps a divide by a runtime scalar as a divide."""

from __future__ import annotations


def x_mean(a):
    """Mean of neighbours along x (centres -> interior x-faces, or faces -> centres)."""
    return 0.5 * (a[1:] + a[:-1])


def z_mean(a):
    return 0.5 * (a[:, 1:] + a[:, :-1])


def second_difference(a_padded, h, axis: int):
    """(a[k+1] - 2 a[k] + a[k-1]) / h^2 along `axis` of an array padded by one on that axis."""
    if axis == 0:
        return (a_padded[2:] - 2 * a_padded[1:-1] + a_padded[:-2]) * (1.0 / h**2)
    return (a_padded[:, 2:] - 2 * a_padded[:, 1:-1] + a_padded[:, :-2]) * (1.0 / h**2)


def centred_difference(a_padded, h, axis: int):
    """(a[k+1] - a[k-1]) / (2h) along `axis` of an array padded by one on that axis."""
    if axis == 0:
        return (a_padded[2:] - a_padded[:-2]) * (0.5 / h)
    return (a_padded[:, 2:] - a_padded[:, :-2]) * (0.5 / h)
