"""The cutoff law's transcendental u^(2/3): the options issue 16 asked to measure, in XLA float64.

    python benchmarks/law_options.py

ns per element (process CPU time, medians of five; 100 evaluations in one compiled loop over
the 63 488 faces of a 64-member 32^2 batch) and the largest relative error against NumPy's
float64 exp(2/3 log u).
"""
import time
import numpy as np
import jax
import jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
u = jnp.asarray(np.random.default_rng(0).uniform(0.01, 0.5, 64 * 32 * 31))
fs = {"exp(2/3 log u)": lambda u: jnp.exp((2 / 3) * jnp.log(u)), "cbrt(u)^2": lambda u: jnp.square(jnp.cbrt(u)),
      "u**(2/3)": lambda u: u ** (2 / 3), "f32 exp(log)": lambda u: jnp.exp((2 / 3) * jnp.log(u.astype(jnp.float32))).astype(jnp.float64),
      "2u+1": lambda u: 2 * u + 1}
res = {}
for name, f in fs.items():
    g = jax.jit(lambda u, f=f: jax.lax.fori_loop(0, 100, lambda i, a: a + f(u + i * 1e-9), jnp.zeros_like(u)))
    g(u).block_until_ready()
    ts = []
    for _ in range(5):
        t = time.process_time()
        g(u).block_until_ready()
        ts.append(time.process_time() - t)
    res[name] = np.median(ts) / (100 * u.size) * 1e9
ref = np.exp((2/3) * np.log(np.asarray(u)))
print({k: f"{v:.2f} ns" for k, v in res.items()})
print("cbrt^2 rel err", float(np.max(np.abs(np.square(np.cbrt(np.asarray(u))) - ref) / ref)),
      "f32 rel err", float(np.max(np.abs(np.asarray(fs['f32 exp(log)'](u)) - ref) / ref)))
