"""log for the step's hot loops: in float64 a polynomial that XLA vectorises; jnp.log otherwise.

On the CPU, XLA's float64 `log` is a call to a scalar routine, and a fused loop that holds it is not
vectorised (its exp is: no such function is needed for it). The law's power exp(beta log u) made
the centred float64 step's largest kernel; with the log below that step is 1.19x faster at 32^2
(`python -m benchmarks step`). Use it where the log sits in a kernel with other work, or in a buffer of
its own where several stencils read it (`jgran.core.upwind.log_density`): fused into each reader, it
would be evaluated again at every shifted access.

It is fdlibm's `__ieee754_log`, with the reduction to [sqrt(1/2), sqrt(2)) by integer arithmetic on
the bits (as musl's log does), written with jnp
operations that XLA fuses and vectorises: within 1 ulp of the correctly rounded value
(`tests/test_fast_paths.py`), so the solver's numbers change to rounding only. Its derivative is
that of log (a custom JVP: the bit arithmetic is never differentiated). Subnormal arguments count as
zero, as in XLA's CPU code. float32 (whose XLA log is vectorised) uses jnp.log.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

# fdlibm e_log.c: log(1 + f) = f - f^2/2 + s (f^2/2 + R(s^2)), s = f / (2 + f)
_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01, 2.222219843214978396e-01,
       1.818357216161805012e-01, 1.531383769920937332e-01, 1.479819860511658591e-01)
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10  # ln 2 = hi + lo, hi exact in 32 bits
_SQRT_HALF_BITS = 0x3FE6A09E667F3BCD
_EXPONENT_MASK = -(1 << 52)  # 0xFFF0000000000000 as int64: the sign and exponent bits
_TINY = 2.2250738585072014e-308  # the smallest normal float64


@jax.custom_jvp
def _log64(x):
    bits = lax.bitcast_convert_type(x, jnp.int64)
    tmp = bits - _SQRT_HALF_BITS
    k = (tmp >> 52).astype(x.dtype)  # x = 2^k z, z in [sqrt(1/2), sqrt(2))
    z = lax.bitcast_convert_type(bits - (tmp & _EXPONENT_MASK), x.dtype)
    f = z - 1.0
    s = f / (2.0 + f)
    s2 = s * s
    s4 = s2 * s2
    r = s4 * (_LG[1] + s4 * (_LG[3] + s4 * _LG[5])) + s2 * (_LG[0] + s4 * (_LG[2] + s4 * (_LG[4] + s4 * _LG[6])))
    half_f2 = 0.5 * f * f
    out = k * _LN2_HI - ((half_f2 - (s * (half_f2 + r) + k * _LN2_LO)) - f)
    out = jnp.where(x == jnp.inf, jnp.inf, out)
    out = jnp.where(x < _TINY, -jnp.inf, out)  # 0 and subnormals (zero to XLA's CPU code)
    return jnp.where((x < 0) | jnp.isnan(x), jnp.nan, out)


@_log64.defjvp
def _log64_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _log64(x), dx / x


def log(x):
    """Natural logarithm, elementwise (float64: vectorisable, within 1 ulp; other dtypes: jnp.log)."""
    x = jnp.asarray(x)
    return _log64(x) if jnp.result_type(x) == jnp.float64 else jnp.log(x)
