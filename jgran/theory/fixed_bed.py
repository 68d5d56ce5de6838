"""The non-uniform fixed bed (Gamma = 0, v = 0): eq. 7 read consistently.

The printed eq. 7, V0(rho) = (c0/rho) grad rho, is not the static balance of
the z equation (docs/paper-notes.md item 1). With v = 0 and Gamma = 0 that balance is

    0 = -V0(rho)/tau - (T/rho) d_z rho     =>     d_z ln rho = -V0(rho) / (tau T),

which Appendix B's Q(z) = -rho0'/rho0 = V0/(tau T) agrees with. The profile is
fixed by the mass constraint  int_0^Lz rho dz = mean_density * Lz  (the lid
holds the grains in). With the cutoff law rho reaches rho_c at a finite depth
((rho_c - rho)^(1 - beta) is linear in z there) and stays locked below it.

Both profiles here are references, computed on the host to NumPy arrays (not differentiable:
the mass constraint is met by bisection), always in float64 whatever precision the runs use
(`_float64`): the ODE's tolerances (rtol 1e-11) are below float32's rounding, where Tsit5 could
never meet them (issue 24 item 1). A law made in float32 keeps its float32-rounded numbers, so
the profile is that of the law the float32 run integrates.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..integrate.stepper import diffeqsolve


def _float64(fn):
    """Run `fn` with JAX in float64 (`jax.enable_x64`), whatever the process's precision is."""
    import functools

    def as64(law):  # the law's leaves as float64 (a float32 law keeps its rounded values): one compile for both
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64) if eqx.is_inexact_array(x) else x, law)

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.enable_x64(True):
            if "law" in kwargs:
                kwargs["law"] = as64(kwargs["law"])
            else:
                args = (as64(args[0]),) + args[1:]
            return fn(*args, **kwargs)

    return wrapped


@eqx.filter_jit
def _descend(s_top, law, tau, te, lz, z_out):
    """Integrate (ln rho, mass above) from the lid z = Lz down to the plate: (rho at z_out, mass, ok).

    The solver's result is returned and checked by the caller (`jgran.integrate.stepper.diffeqsolve`).
    """

    def f(z, y, args):
        s, _ = y
        rho = jnp.exp(s)
        return -law(rho) / (tau * te), -rho  # d/dz; integrated downwards, so mass grows

    sol = diffeqsolve(
        diffrax.ODETerm(f),
        diffrax.Tsit5(),
        lz,
        0.0,
        -lz / 256,
        (s_top, jnp.zeros_like(s_top)),
        saveat=diffrax.SaveAt(ts=z_out, t1=True),
        stepsize_controller=diffrax.PIDController(rtol=1e-11, atol=1e-13),
        max_steps=100_000,
        throw=False,
    )
    s, m = sol.ys
    return jnp.exp(s[:-1]), m[-1], sol.result == diffrax.RESULTS.successful


@_float64
def fixed_bed_profile(law, tau, te, lz, mean_density, z=None):
    """rho(z) of the fixed bed with the given mean density, at heights `z`.

    **Arguments:**

    - `law`: the V0 law; `tau`, `te`: relaxation time and T; `lz`: box height.
    - `mean_density`: the fill; must be below the law's cutoff, if it has one.
    - `z`: heights (default: 256 points); any order.

    **Returns:** `(z, rho)` as NumPy float64 arrays (computed in float64 in either precision).
    """
    lz = float(lz)
    mean_density = float(mean_density)
    z = np.linspace(0.0, lz, 257) if z is None else np.asarray(z, dtype=float)
    order = np.argsort(-z)  # diffrax saves in the direction of integration: downwards
    z_desc = jax.device_put(z[order])  # (jnp.asarray of a NumPy array compiles a program per shape)
    target = mean_density * lz
    cutoff = getattr(law, "cutoff", None)
    if cutoff is not None and mean_density >= float(cutoff):
        raise ValueError(f"mean density {mean_density} >= rho_c = {float(cutoff)}: the fixed bed is uniform and locked")
    tau, te = jnp.asarray(float(tau)), jnp.asarray(float(te))

    def descend(s_top):
        rho, m, ok = _descend(jax.device_put(np.float64(s_top)), law, tau, te, lz, z_desc)
        if not bool(ok):
            raise RuntimeError(f"the fixed-bed ODE did not integrate (lid density {np.exp(s_top):.3g}, "
                               f"tau {float(tau)}, T {float(te)}, Lz {lz}): diffrax stopped before the plate: its step limit, or a value that is not finite")
        return rho, m

    def mass(s_top):
        return float(descend(s_top)[1])

    lo, hi = np.log(mean_density) - 60.0, np.log(mean_density)  # the lid density is below the mean
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mass(mid) < target else (lo, mid)
        if hi - lo < 1e-14:
            break
    rho_desc, _ = descend(0.5 * (lo + hi))
    rho = np.empty_like(z)
    rho[order] = np.asarray(rho_desc)
    return z, rho


def locked_height(z, rho, rho_c, tol=1e-6):
    """Height of the locked layer (rho within tol of rho_c) of a profile."""
    locked = np.asarray(rho) >= float(rho_c) - tol
    return float(np.max(np.asarray(z)[locked], initial=0.0))


@eqx.filter_jit
def _descend_discrete(u_top, law, tau, te, dz, nz: int):
    """ln rho of the cells from the lid down, each from the face balance with the one above it."""
    v_bound = jnp.abs(law(jnp.zeros_like(u_top)))

    def down(u_above, _):
        lo, hi = u_above, u_above + dz * v_bound / (tau * te) + 1e-12

        def h(u):  # increasing in u for a law whose V0 falls with rho
            return te * (u - u_above) / dz - law(jnp.exp(0.5 * (u + u_above))) / tau

        def bisect(_, b):
            lo, hi = b
            mid = 0.5 * (lo + hi)
            return jnp.where(h(mid) < 0, mid, lo), jnp.where(h(mid) < 0, hi, mid)

        lo, hi = jax.lax.fori_loop(0, 200, bisect, (lo, hi))
        u = 0.5 * (lo + hi)
        return u, u

    _, below = jax.lax.scan(down, u_top, None, length=nz - 1)
    return jnp.concatenate([u_top[None], below])[::-1]  # plate first


@_float64
def discrete_profile(law, tau, te, dz, nz: int, mean_density):
    """The exact rest state (v = 0, Gamma = 0) of the upwind scheme in a column of `nz` cells.

    Its z equation at rest is the face balance (`jgran.core.upwind`)

        T (ln rho[j+1] - ln rho[j]) / dz = -V0(sqrt(rho[j] rho[j+1])) / tau,

    solved cell by cell from the lid down, the lid density chosen (bisection)
    so that the mean is `mean_density`. It is eq. 7 to O(dz^2). For laws whose
    V0 >= 0 falls with rho (cutoff, long tail). **Returns:** rho, plate first (NumPy float64, computed in
    float64 in either precision).
    """
    dz, tau, te = jnp.asarray(float(dz)), jnp.asarray(float(tau)), jnp.asarray(float(te))
    target = float(mean_density)

    def mean(u_top):
        return float(jnp.mean(jnp.exp(_descend_discrete(jnp.asarray(u_top), law, tau, te, dz, int(nz)))))

    lo, hi = np.log(np.finfo(float).tiny), np.log(target)  # the lid density is below the mean
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mean(mid) < target else (lo, mid)
        if hi - lo < 1e-15:
            break
    return np.exp(np.asarray(_descend_discrete(jnp.asarray(0.5 * (lo + hi)), law, tau, te, dz, int(nz))))
