"""Chi-square quantiles, computed as ``scipy.stats.chi2`` computes them (the same special
functions, the same values bit for bit) without importing ``scipy.stats``, whose import takes
about a second — paid by every fleet program, sweep and test process at start-up."""

from __future__ import annotations

from scipy.special import chdtri, gammaincinv

__all__ = ["chi2_ppf", "chi2_isf"]


def chi2_ppf(p, dof):
    """The value a chi-square variable of ``dof`` degrees of freedom is below with probability ``p``."""
    return 2.0 * gammaincinv(0.5 * dof, p)


def chi2_isf(p, dof):
    """The value a chi-square variable of ``dof`` degrees of freedom exceeds with probability ``p``."""
    return chdtri(dof, p)
