"""Fast tests of jaxnav.models: shapes, encode/classify split, ConvLSTM vs NumPy, config, bf16, training."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxnav import models, schema
from jaxnav.errors import ConfigError
from jaxnav.models.convlstm import ConvLSTM, zero_carry
from jaxnav.render import memory


def tiny_config(**overrides):
  cfg = schema.defaults((models.MODEL,)).model
  cfg.width = 0.25
  cfg.convlstm_features = 8
  cfg.victim_embed_dim = 8
  cfg.head_hidden = 16
  cfg.num_actions = 5
  cfg.update(overrides)
  return cfg


def key(seed):
  # RBG keys: threefry init of a conv net takes ~8 s to compile on CPU, RBG ~1.5 s.
  return jax.random.key(seed, impl='rbg')


def random_inputs(seed, b, t, hw=64):
  rng = np.random.default_rng(seed)
  depth = rng.uniform(size=(b, t, hw, hw, 1)).astype(np.float32)
  victim = (10.0 * rng.normal(size=(b, 4))).astype(np.float32)
  return jnp.asarray(depth), jnp.asarray(victim)


def randomize(params, seed, scale=0.3):
  """Replaces every leaf with N(0, scale^2) so zero-initialised biases/peepholes matter."""
  rng = np.random.default_rng(seed)
  return jax.tree_util.tree_map(
      lambda x: jnp.asarray(scale * rng.normal(size=x.shape), x.dtype), params)


# ---------------------------------------------------------------- helpers

def test_normalize_depth():
  mm = np.array([[0, 500, 10_000, 65_535]], np.uint16)
  out = models.normalize_depth(mm, max_range_m=10.0)
  assert isinstance(out, np.ndarray) and out.dtype == np.float32
  np.testing.assert_allclose(out, [[1.0, 0.05, 1.0, 1.0]], rtol=1e-6)
  out_j = models.normalize_depth(jnp.asarray(mm), max_range_m=10.0)
  np.testing.assert_allclose(np.asarray(out_j), out)


def test_with_coordinates():
  frames = jnp.full((3, 2, 4, 1), 0.5)
  out = np.asarray(models.with_coordinates(frames))
  assert out.shape == (3, 2, 4, 5)
  np.testing.assert_allclose(out[0, 0, :, 1], [-0.75, -0.25, 0.25, 0.75])   # x, left to right
  np.testing.assert_allclose(out[0, :, 0, 2], [0.5, -0.5])                  # y, top row up
  np.testing.assert_allclose(out[..., 3], 0.5 * out[..., 1])                # d * x
  np.testing.assert_allclose(out[..., 4], 0.5 * out[..., 2])                # d * y
  np.testing.assert_array_equal(out[..., 0], 0.5)
  with pytest.raises(ValueError, match='coord_channels'):   # a dict config is not type-checked
    models.build_model(dict(schema.defaults((models.MODEL,)).model, coord_channels=1))


def test_pool_readouts_against_numpy():
  h = np.random.default_rng(0).normal(size=(2, 3, 4, 5)).astype(np.float32)   # (B, h, w, F)
  mean = np.asarray(models.pool(jnp.asarray(h), 'mean'))
  np.testing.assert_allclose(mean, h.mean(axis=(1, 2)), rtol=1e-6)
  profiles = np.asarray(models.pool(jnp.asarray(h), 'profiles'))
  want = [np.concatenate([h[b].mean(0).ravel(), h[b].mean(1).ravel()]) for b in range(2)]
  np.testing.assert_allclose(profiles, np.stack(want), rtol=1e-6)          # (B, (w + h) F)
  np.testing.assert_array_equal(np.asarray(models.pool(jnp.asarray(h), 'flatten')), h.reshape(2, -1))
  # a map and its mirror image: the mean cannot tell them apart, the spatial readouts can
  mirror = jnp.asarray(h[:, :, ::-1])
  np.testing.assert_allclose(np.asarray(models.pool(mirror, 'mean')), mean, rtol=1e-6)
  for readout in ('profiles', 'flatten'):
    assert not np.allclose(np.asarray(models.pool(mirror, readout)),
                           np.asarray(models.pool(jnp.asarray(h), readout)))


@pytest.mark.parametrize('readout', ['profiles', 'flatten'])
def test_spatial_readout_model(readout):
  """A model with a spatial readout builds, runs, and its head sees the larger vector."""
  cfg = tiny_config(readout=readout)
  model = models.build_model(cfg)
  depth, victim = random_inputs(0, 2, 2, hw=32)
  params = model.init(key(0), depth, victim)
  logits = model.apply(params, depth, victim)
  assert logits.shape == (2, cfg.num_actions) and np.isfinite(np.asarray(logits)).all()
  h, w, f = 4, 4, cfg.convlstm_features                  # 32x32 at stride 8
  cells = (h + w) * f if readout == 'profiles' else h * w * f
  kernel = params['params']['head_fc']['kernel']
  assert kernel.shape == (cells + cfg.victim_embed_dim, cfg.head_hidden)


def test_count_params():
  assert models.count_params({'a': jnp.zeros((2, 3)), 'b': [jnp.zeros(4)]}) == 10


@pytest.mark.parametrize('field,value', [
    ('backbone', 'resnet50'),
    ('feature_stride', 32),
    ('norm', 'batch'),
    ('dtype', 'float16'),
    ('width', 0.0),
    ('convlstm_features', 0),
    ('convlstm_kernel', 4),
    ('victim_embed_dim', -1),
    ('head_hidden', 0),
    ('num_actions', 0),
    ('dropout', 1.0),
    ('readout', 'max'),
])
def test_config_validation(field, value):
  cfg = schema.defaults((models.MODEL,)).model
  cfg[field] = value
  with pytest.raises(ValueError, match=field):
    models.build_model(cfg)
  with pytest.raises(ValueError, match=field):
    models.DroneActionNet(models.ModelSpec(**cfg))


def test_config_unknown_field():
  cfg = dict(schema.defaults((models.MODEL,)).model)
  cfg['convlstm_featurs'] = 8
  with pytest.raises(ValueError, match='convlstm_featurs'):
    models.build_model(cfg)


# ---------------------------------------------------------------- ConvLSTM vs NumPy

def np_conv_same(x, k):
  """'SAME' cross-correlation, stride 1: x (B, H, W, Ci), k (kh, kw, Ci, Co) -> (B, H, W, Co)."""
  kh, kw = k.shape[:2]
  b, h, w, _ = x.shape
  xp = np.pad(x, ((0, 0), (kh // 2, kh // 2), (kw // 2, kw // 2), (0, 0)))
  out = np.zeros((b, h, w, k.shape[-1]))
  for dy in range(kh):
    for dx in range(kw):
      out += np.einsum('bhwc,co->bhwo', xp[:, dy:dy + h, dx:dx + w], k[dy, dx])
  return out


def np_convlstm(xs, p, features, forget_bias, peepholes):
  """Step-by-step NumPy ConvLSTM over xs (B, T, H, W, C); returns hs (B, T, H, W, F)."""
  sig = lambda z: 1.0 / (1.0 + np.exp(-z))
  b, t, h, w, _ = xs.shape
  c = np.zeros((b, h, w, features))
  hid = np.zeros((b, h, w, features))
  kern = np.asarray(p['gates']['kernel'], np.float64)
  bias = np.asarray(p['gates']['bias'], np.float64)
  pw = {n: np.asarray(p[n], np.float64) if peepholes else 0.0 for n in ('w_ci', 'w_cf', 'w_co')}
  hs = []
  for step in range(t):
    z = np_conv_same(np.concatenate([xs[:, step], hid], -1), kern) + bias
    zi, zf, zg, zo = np.split(z, 4, axis=-1)
    i = sig(zi + pw['w_ci'] * c)
    f = sig(zf + forget_bias + pw['w_cf'] * c)
    c = f * c + i * np.tanh(zg)
    o = sig(zo + pw['w_co'] * c)
    hid = o * np.tanh(c)
    hs.append(hid)
  return np.stack(hs, 1)


@pytest.mark.parametrize('peepholes', [False, True])
def test_convlstm_matches_numpy(peepholes):
  feats, fb = 4, 1.0
  layer = ConvLSTM(features=feats, kernel_size=3, peepholes=peepholes, forget_bias=fb)
  xs = jnp.asarray(np.random.default_rng(0).normal(size=(2, 4, 6, 5, 3)), jnp.float32)
  params = randomize(jax.jit(layer.init)(key(1), xs), 2)
  cell_p = params['params']['cell']
  assert ('w_ci' in cell_p) == peepholes
  if peepholes:
    assert cell_p['w_ci'].shape == (6, 5, feats)
  ref = np_convlstm(np.asarray(xs, np.float64), cell_p, feats, fb, peepholes)

  (c_last, h_last), hs = jax.jit(layer.apply)(params, xs)
  np.testing.assert_allclose(np.asarray(hs), ref, atol=1e-5)
  np.testing.assert_allclose(np.asarray(h_last), ref[:, -1], atol=1e-5)

  # The streaming path: one `step` at a time from the zero carry gives the same sequence.
  step = jax.jit(functools.partial(layer.apply, method=layer.step))
  carry = zero_carry(2, 6, 5, feats)
  for t in range(xs.shape[1]):
    carry, h_t = step(params, carry, xs[:, t])
    np.testing.assert_allclose(np.asarray(h_t), ref[:, t], atol=1e-5)
  np.testing.assert_allclose(np.asarray(carry[0]), np.asarray(c_last), atol=1e-6)


# ---------------------------------------------------------------- DroneActionNet

@pytest.mark.parametrize('backbone', ['small_cnn', 'mobilenet_v3_small'])
def test_net_shapes_and_encode_classify(backbone):
  cfg = tiny_config(backbone=backbone)
  model = models.build_model(cfg)
  depth, victim = random_inputs(0, b=2, t=3)
  params = jax.jit(model.init)(key(1), depth, victim)

  fwd = jax.jit(model.apply)
  encode = jax.jit(functools.partial(model.apply, method=model.encode))
  classify = jax.jit(functools.partial(model.apply, method=model.classify))

  logits = fwd(params, depth, victim)
  assert logits.shape == (2, cfg.num_actions) and logits.dtype == jnp.float32
  assert np.all(np.isfinite(np.asarray(logits)))

  # T=1 (CNN-only ablation) with the same params.
  logits1 = fwd(params, depth[:, :1], victim)
  assert logits1.shape == (2, cfg.num_actions)

  # Feature map is spatial at output stride 8.
  feats = encode(params, depth.reshape((6, 64, 64, 1)))
  assert feats.shape[:3] == (6, 8, 8) and feats.dtype == jnp.float32

  # __call__ == classify(encode(frames)); per-frame encoding (ring buffer) agrees too.
  split = classify(params, feats.reshape((2, 3) + feats.shape[1:]), victim)
  np.testing.assert_array_equal(np.asarray(split), np.asarray(logits))
  per_frame = jnp.stack([encode(params, depth[:, t]) for t in range(3)], axis=1)
  np.testing.assert_allclose(
      np.asarray(classify(params, per_frame, victim)), np.asarray(logits), rtol=1e-5, atol=1e-5)

  # Other stride / input sizes / coordinate channels: shapes only (no compile).
  for stride, (hh, ww), coords in [(16, (64, 64), False), (8, (96, 128), False), (8, (64, 64), True)]:
    m = models.build_model(tiny_config(backbone=backbone, feature_stride=stride, coord_channels=coords))
    d = jax.ShapeDtypeStruct((1, 2, hh, ww, 1), jnp.float32)
    v = jax.ShapeDtypeStruct((1, 4), jnp.float32)
    p = jax.eval_shape(m.init, key(0), d, v)
    f = jax.eval_shape(functools.partial(m.apply, method=m.encode), p,
                       jax.ShapeDtypeStruct((2, hh, ww, 1), jnp.float32))
    assert f.shape[1:3] == (hh // stride, ww // stride)
    assert jax.eval_shape(m.apply, p, d, v).shape == (1, cfg.num_actions)
    stem = p['params']['cnn']['conv0' if backbone == 'small_cnn' else 'stem']['kernel']
    assert stem.shape[2] == (5 if coords else 1)            # the stem sees depth (+ coordinates)


def test_odometry_input_is_used_and_required():
  m = models.build_model(tiny_config(odometry_embed_dim=4))
  depth, victim = random_inputs(0, b=2, t=2)
  odo = jnp.asarray(np.random.default_rng(1).normal(size=(2, models.ODOMETRY_DIM)), jnp.float32)
  params = randomize(jax.jit(functools.partial(m.init, odometry=odo))(key(0), depth, victim), 2)
  fwd = jax.jit(m.apply)
  a, b = fwd(params, depth, victim, None, odo), fwd(params, depth, victim, None, -odo)
  assert not np.allclose(np.asarray(a), np.asarray(b))
  assert params['params']['odometry_embed']['kernel'].shape == (models.ODOMETRY_DIM, 4)
  with pytest.raises(ValueError, match='odometry'):
    m.apply(params, depth, victim)
  # without the field the input is ignored (and no parameters are made for it)
  plain = models.build_model(tiny_config())
  p0 = jax.eval_shape(functools.partial(plain.init, odometry=odo), key(0), depth, victim)
  assert 'odometry_embed' not in p0['params']


def test_victim_change_input():
  m = models.build_model(tiny_config(victim_change=True))
  depth, _ = random_inputs(0, b=2, t=3)
  rng = np.random.default_rng(3)
  victims = jnp.asarray(10.0 * rng.normal(size=(2, 3, 4)), jnp.float32)     # one per frame
  params = randomize(jax.jit(m.init)(key(0), depth, victims), 2)
  assert params['params']['victim_embed']['kernel'].shape == (8, 8)         # [v_T, gain dv]
  got = m.apply(params, victims, method=m.victim_input)
  change = m.spec.victim_change_gain * (victims[:, -1] - victims[:, -2])
  want = np.concatenate([victims[:, -1], change], -1)
  np.testing.assert_allclose(got, want, rtol=1e-6)
  fwd = jax.jit(m.apply)
  older = victims.at[:, 0].add(5.0)          # frames before the last two do not matter
  np.testing.assert_allclose(fwd(params, depth, victims), fwd(params, depth, older), atol=1e-6)
  before = victims.at[:, 1].add(1.0)         # the frame before the last does
  assert not np.allclose(fwd(params, depth, victims), fwd(params, depth, before), atol=1e-4)
  with pytest.raises(ValueError, match='victim_change.*B, T, 4'):
    m.apply(params, depth, victims[:, -1])
  # without the field only the last vector is read: (B, T, 4) and (B, 4) give the same
  plain = models.build_model(tiny_config())
  p0 = randomize(jax.jit(plain.init)(key(0), depth, victims), 2)
  np.testing.assert_allclose(plain.apply(p0, depth, victims),
                             plain.apply(p0, depth, victims[:, -1]), atol=1e-6)
  with pytest.raises(ValueError, match='victim_change'):        # a dict config is not type-checked
    models.build_model(dict(schema.defaults((models.MODEL,)).model, victim_change=1))


def test_clearance_change_input():
  m = models.build_model(tiny_config(ring=4, clearance_change=True))
  depth, victim = random_inputs(0, b=2, t=3)
  rng = np.random.default_rng(4)
  clear = jnp.asarray(rng.uniform(0.0, 5.0, size=(2, 3, 4)), jnp.float32)   # one per frame
  params = randomize(jax.jit(functools.partial(m.init, clearance=clear))(key(0), depth, victim), 2)
  assert params['params']['memory_embed']['kernel'].shape == (8, 16)         # [c_T, gain dc]
  got = m.apply(params, clear, method=m.clearance_input)
  change = m.spec.victim_change_gain * (clear[:, -1] - clear[:, -2])
  np.testing.assert_allclose(got, np.concatenate([clear[:, -1], change], -1), rtol=1e-6)
  fwd = jax.jit(lambda p, c: m.apply(p, depth, victim, clearance=c))
  older = clear.at[:, 0].add(1.0)            # frames before the last two do not matter
  np.testing.assert_allclose(fwd(params, clear), fwd(params, older), atol=1e-6)
  closing = clear.at[:, 1, 1].add(2.0)       # the left heading was clearer a frame ago
  assert not np.allclose(fwd(params, clear), fwd(params, closing), atol=1e-4)
  with pytest.raises(ValueError, match='clearance_change.*B, T, D'):
    m.apply(params, depth, victim, clearance=clear[:, -1])
  # without the field only the last clearance is read: (B, T, D) and (B, D) give the same
  plain = models.build_model(tiny_config(ring=4))
  p0 = randomize(jax.jit(functools.partial(plain.init, clearance=clear))(key(0), depth, victim), 2)
  np.testing.assert_allclose(plain.apply(p0, depth, victim, clearance=clear),
                             plain.apply(p0, depth, victim, clearance=clear[:, -1]), atol=1e-6)
  with pytest.raises(ConfigError, match='clearance_change.*no clearance'):
    models.build_model(tiny_config(clearance_change=True))


def test_ego_motion_leaves_what_moves_by_itself():
  """A drone flying through still points: the clearance's change less its own motion is zero
  in every heading where the same point blocks the tube in both frames (render.memory's
  clearance is linear in the drone's position along a heading), and what a point moving by
  itself adds is its own closing speed."""
  m = models.build_model(tiny_config(ring=16, clearance_change=True, ego_motion=True))
  plain = models.build_model(tiny_config(ring=16, clearance_change=True))
  dt, gain = m.spec.frame_dt_s, m.spec.victim_change_gain
  points = jnp.array([[[3.0, 0.2, 1.0], [-0.3, 2.5, 1.1], [-2.0, -2.0, 0.9]]])   # world
  seen = memory.PointMemory(points=points, valid=jnp.ones((1, 3), bool), count=jnp.int32(1))
  quat, velocity = jnp.array([1.0, 0.0, 0.0, 0.0]), np.array([1.2, 0.5, 0.0])     # yaw 0
  before, now = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]) + velocity * dt
  clear = lambda pos, mem=seen: memory.clearance(mem, jnp.asarray(pos, jnp.float32), quat, 16,
                                                 0.75, 5.0)
  window = jnp.stack([clear(before), clear(now)])[None]                          # (1, 2, 16)
  odometry = jnp.asarray(np.r_[velocity, 0, 0, 0], jnp.float32)[None]
  blocked = np.asarray((window[0] < 5.0).all(0))
  assert blocked.sum() >= 3 and not blocked.all()
  got = np.asarray(m.clearance_input(window, odometry))
  np.testing.assert_allclose(got[:, :16], window[:, -1])
  np.testing.assert_allclose(got[0, 16:], 0.0, atol=1e-4)             # nothing moves by itself
  change = np.asarray(plain.clearance_input(window))[0, 16:]
  assert np.abs(change[blocked]).max() > 0.5                            # the drone's own motion
  np.testing.assert_allclose(change[~blocked], 0.0)
  # the point ahead flies at the drone at 3 m/s: it alone is left, at its closing speed
  moved = memory.PointMemory(points=points.at[0, 0, 0].add(-3.0 * dt), valid=seen.valid,
                             count=seen.count)
  closing = jnp.stack([clear(before), clear(now, moved)])[None]
  got = np.asarray(m.clearance_input(closing, odometry))[0, 16:]
  assert got[0] == pytest.approx(-3.0 * dt * gain, abs=1e-4)
  np.testing.assert_allclose(np.delete(got, 0), 0.0, atol=1e-4)
  with pytest.raises(ValueError, match='ego_motion.*odometry'):
    m.clearance_input(window)
  with pytest.raises(ConfigError, match='ego_motion.*clearance_change = True'):
    models.build_model(tiny_config(ring=16, ego_motion=True))


def test_bfloat16_close_to_float32():
  depth, victim = random_inputs(0, b=2, t=2)
  m32 = models.build_model(tiny_config(peepholes=True))
  m16 = models.build_model(tiny_config(peepholes=True, dtype='bfloat16'))
  params = jax.jit(m32.init)(key(1), depth, victim)
  assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves(params))
  l32 = np.asarray(jax.jit(m32.apply)(params, depth, victim))
  l16 = jax.jit(m16.apply)(params, depth, victim)
  assert l16.dtype == jnp.float32
  l16 = np.asarray(l16)
  assert np.all(np.isfinite(l16))
  np.testing.assert_allclose(l16, l32, atol=0.05 * np.abs(l32).max() + 1e-2)


def test_adam_reduces_loss():
  cfg = tiny_config(dropout=0.1)
  model = models.build_model(cfg)
  depth, victim = random_inputs(0, b=8, t=2, hw=32)
  labels = jnp.arange(8) % cfg.num_actions
  params = jax.jit(model.init)(key(1), depth, victim)
  tx = optax.adam(3e-3)
  opt_state = tx.init(params)

  @jax.jit
  def train_step(params, opt_state, rng):
    def loss_fn(params):
      logits = model.apply(params, depth, victim, train=True, rngs={'dropout': rng})
      return optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss

  losses = []
  for k in range(30):
    params, opt_state, loss = train_step(params, opt_state, key(k))
    losses.append(float(loss))
  assert np.all(np.isfinite(losses))
  assert np.mean(losses[-3:]) < 0.7 * losses[0], losses
