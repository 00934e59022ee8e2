"""GPU diagnosis (`bash experiments/gpu_bench.sh diag`): does the batched scene equal the single-scene sample, and does matmul precision move depth?"""
import jax, jax.numpy as jnp, numpy as np
from jaxnav import config as jconfig
from jaxnav.data import rollout
from jaxnav.render import raycast
from jaxnav.sim.env import Env
cfg = jconfig.defaults(); env = Env(cfg)
n = 8
keys = jax.vmap(lambda e: rollout.episode_keys(cfg.seed, e))(jnp.arange(n))
batched = jax.jit(jax.vmap(env.sample_scene))(keys[:, 0])
sample = rollout.scene_sampler(env, cfg.seed)
for e in range(n):
  single = sample(jnp.int32(e))
  d = jax.tree.map(lambda a, b: float(np.max(np.abs(np.asarray(a)[e] - np.asarray(b)))) if np.asarray(b).size else 0.0, batched, single)
  worst = max(jax.tree.leaves(d))
  print(f"scene {e}: max |batched - single| over fields = {worst:.3g}", {k: v for k, v in d.__dict__.items() if v > 1e-4} if worst > 1e-4 else "")
models, states, _ = jax.jit(lambda e: rollout.init_batch(env, cfg.seed, e))(jnp.arange(n))
gather = jax.vmap(lambda m, s: env.render_groups.gather(s.data.geom_xpos, s.data.geom_xmat, m.geom_size), in_axes=(env.model_in_axes(), 0))
prims = gather(models, states)
cp = states.data.cam_xpos[:, env.camera_id]; cm = states.data.cam_xmat[:, env.camera_id].reshape(n, 3, 3)
# the renderer without its full_precision wrapper (device default) vs with it (HIGHEST)
raw = jax.vmap(lambda p, c, m: raycast._render.__wrapped__(p, c, m, env.camera)[0])
fixed = jax.vmap(lambda p, c, m: raycast.render_depth(p, c, m, env.camera))
lo = np.asarray(jax.jit(raw)(prims, cp, cm))
hi = np.asarray(jax.jit(fixed)(prims, cp, cm))
err = np.abs(lo - hi)
print(f"device-default vs HIGHEST matmul precision: max {err.max():.3f} m, "
      f"{100 * np.mean(err > 1e-3):.3f}% px > 1 mm")
