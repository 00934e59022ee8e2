"""Declarative config sections: every field once, with its default, the values it allows and its meaning.

Each stage of the data flow owns its section (`jaxnav/scene/config.py` declares `scene`,
`jaxnav/sim/config.py` declares `sim`, ...). From the declarations come the defaults
(`Section.defaults`), the validation with nearest-name suggestions (`validate`), the
documented field list (`describe`, `python -m jaxnav.config`), and the versioned JSON a run
saves its config as (`dump`, `load`).

A field's check is a small object: `Int(1)` is an integer >= 1, `Num(0, open_lo=True)` a
positive finite number, `Choice("a", "b")` one of those, `MinMax(0)` a (min, max) pair with
0 <= min <= max, and so on; `describe()` says what it allows in words. Checks that tie
several fields together are functions of the whole config, listed with the section that
owns the later field.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
from typing import Any, Callable, Sequence

import ml_collections

from jaxnav.errors import ConfigError

# Version of the saved config layout (`dump`). A saved config of an older version is brought
# up to date by MIGRATIONS[v] (v -> v + 1) in turn; fields renamed or added with a value that
# reproduces what was saved before get a migration here.
CONFIG_VERSION = 15
VERSION_KEY = "config_version"


def _migrate_0(saved: dict) -> dict:
  """0 -> 1: the model's input contract became part of its section (its depth range was the
  camera's, its scales were constants)."""
  model = saved.get("model")
  if isinstance(model, dict):
    camera = saved.get("camera") or {}
    model.setdefault("depth_max_m", camera.get("max_range_m", 12.0))
    model.setdefault("victim_scale_m", 20.0)
    model.setdefault("odometry_scale", 2.0)
    model.setdefault("victim_change_gain", 10.0)
  return saved


def _migrate_1(saved: dict) -> dict:
  """1 -> 2: depth can pass through a sensor model (off before: the ideal depth)."""
  if isinstance(saved.get("data"), dict):
    saved["data"].setdefault("sensor_noise", False)
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("sensor_noise", False)
    saved.setdefault("sensor", dict(model="stereo", std_at_1m_m=0.01, quantum_at_1m_m=0.002,
                                    edge_jump_m=0.5, edge_dropout=0.5, far_dropout=0.5))
  return saved


def _migrate_2(saved: dict) -> dict:
  """2 -> 3: the model can also fly over the rules' action (not flown before)."""
  if isinstance(saved.get("dagger"), dict):
    saved["dagger"].setdefault("rules_prior", 0.0)
    saved["dagger"].setdefault("record_over_rules", False)
  return saved


def _migrate_3(saved: dict) -> dict:
  """3 -> 4: a model can learn over the rules' action (it learned alone before)."""
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("rules_prior", 0.0)
  return saved


def _migrate_4(saved: dict) -> dict:
  """4 -> 5: the drone can carry a ring of range cameras, and a model read it (none before)."""
  if isinstance(saved.get("camera"), dict):
    saved["camera"].setdefault("ring_pixels", 0)
    saved["camera"].setdefault("ring_range_m", 5.0)
  if isinstance(saved.get("model"), dict):
    saved["model"].setdefault("ring", False)
  return saved


def _migrate_5(saved: dict) -> dict:
  """5 -> 6: the loss can add the expected cost under the expert's scores (none before)."""
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("cost_weight", 0.0)
  return saved


def _migrate_6(saved: dict) -> dict:
  """6 -> 7: the ring's clearance can have 8 or 16 headings (four before), and a model's
  `ring` counts the headings it embeds (True / False before: four / none)."""
  if isinstance(saved.get("camera"), dict):
    saved["camera"].setdefault("ring_directions", 4)
  if isinstance(saved.get("model"), dict) and isinstance(saved["model"].get("ring"), bool):
    saved["model"]["ring"] = 4 if saved["model"]["ring"] else 0
  return saved


def _migrate_7(saved: dict) -> dict:
  """7 -> 8: a model can read the clearance's change over the window (its last value only
  before)."""
  if isinstance(saved.get("model"), dict):
    saved["model"].setdefault("clearance_change", False)
  return saved


def _migrate_8(saved: dict) -> dict:
  """8 -> 9: the rounds can be chosen by the model over the rules (by the pilot they record
  before)."""
  if isinstance(saved.get("dagger"), dict):
    saved["dagger"].setdefault("choose_by", "recorded")
  return saved


def _migrate_9(saved: dict) -> dict:
  """9 -> 10: a run's own flights can be vetoed from near scenery (only `fly --veto` before)."""
  if isinstance(saved.get("dagger"), dict):
    saved["dagger"].setdefault("veto", False)
  return saved


def _migrate_10(saved: dict) -> dict:
  """10 -> 11: the windows beside a bird can weigh more in the loss."""
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("bird_weight", 1.0)
    saved["train"].setdefault("bird_radius_m", 3.0)
  return saved


def _migrate_11(saved: dict) -> dict:
  """11 -> 12: a run can score, keep and fly the moving average of its parameters."""
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("average_decay", 0.0)
  return saved


def _migrate_12(saved: dict) -> dict:
  """12 -> 13: the ring's views keep candidates of their own (the camera's before)."""
  camera = saved.get("camera")
  if isinstance(camera, dict) and "candidates" in camera:
    camera.setdefault("ring_candidates", camera["candidates"])
  return saved


def _migrate_13(saved: dict) -> dict:
  """13 -> 14: a model can learn where the birds are beside its actions (it did not before)."""
  if isinstance(saved.get("model"), dict):
    saved["model"].setdefault("bird_headings", 0)
  if isinstance(saved.get("train"), dict):
    saved["train"].setdefault("bird_aux_weight", 5.0)
    saved["train"].setdefault("bird_aux_range_m", 5.0)
  return saved


def _migrate_14(saved: dict) -> dict:
  """14 -> 15: a model can take its own motion out of the clearance's change (it did not),
  and knows the time between its frames (one control step)."""
  if isinstance(saved.get("model"), dict):
    saved["model"].setdefault("ego_motion", False)
    sim = saved.get("sim") if isinstance(saved.get("sim"), dict) else {}
    saved["model"].setdefault("frame_dt_s", float(sim.get("control_dt_s", 0.1)))
  return saved


MIGRATIONS: dict[int, Callable[[dict], dict]] = {0: _migrate_0, 1: _migrate_1, 2: _migrate_2,
                                                 3: _migrate_3, 4: _migrate_4, 5: _migrate_5,
                                                 6: _migrate_6, 7: _migrate_7, 8: _migrate_8,
                                                 9: _migrate_9, 10: _migrate_10, 11: _migrate_11,
                                                 12: _migrate_12, 13: _migrate_13,
                                                 14: _migrate_14}


# ------------------------------------------------------------------------ checks


def _is_int(v) -> bool:
  return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
  return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclasses.dataclass(frozen=True)
class Int:
  """An integer in [lo, hi] (None: unbounded), odd if asked."""
  lo: int | None = None
  hi: int | None = None
  odd: bool = False

  def __call__(self, v) -> str | None:
    ok = (_is_int(v) and (self.lo is None or v >= self.lo) and (self.hi is None or v <= self.hi)
          and (not self.odd or v % 2 == 1))
    return None if ok else f"must be {self.describe()}"

  def describe(self) -> str:
    kind = "an odd integer" if self.odd else "an integer"
    if self.hi is None:
      return kind + ("" if self.lo is None else f" >= {self.lo}")
    return f"{kind} in [{self.lo}, {self.hi}]"


@dataclasses.dataclass(frozen=True)
class Num:
  """A finite number in [lo, hi] ((lo, hi) where open)."""
  lo: float | None = None
  hi: float | None = None
  open_lo: bool = False
  open_hi: bool = False

  def __call__(self, v) -> str | None:
    ok = _is_num(v)
    if ok and self.lo is not None:
      ok = v > self.lo if self.open_lo else v >= self.lo
    if ok and self.hi is not None:
      ok = v < self.hi if self.open_hi else v <= self.hi
    return None if ok else f"must be {self.describe()}"

  def describe(self) -> str:
    if self.lo == 0 and self.open_lo and self.hi is None:
      return "a positive number"
    if self.hi is None:
      return "a number" + ("" if self.lo is None else f" {'>' if self.open_lo else '>='} {self.lo:g}")
    return (f"a number in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}"
            f"{')' if self.open_hi else ']'}")


POSITIVE = Num(0, open_lo=True)
PROBABILITY = Num(0, 1)


@dataclasses.dataclass(frozen=True)
class Bool:
  def __call__(self, v) -> str | None:
    return None if isinstance(v, bool) else "must be True or False"

  def describe(self) -> str:
    return "True or False"


@dataclasses.dataclass(frozen=True)
class Choice:
  options: tuple

  def __init__(self, *options):
    object.__setattr__(self, "options", tuple(options))

  def __call__(self, v) -> str | None:
    return None if v in self.options else f"must be {self.describe()}"

  def describe(self) -> str:
    return "one of " + ", ".join(repr(o) for o in self.options)


@dataclasses.dataclass(frozen=True)
class MinMax:
  """A (min, max) pair of numbers with lo <= min <= max."""
  lo: float = 0.0

  def __call__(self, v) -> str | None:
    ok = (isinstance(v, (tuple, list)) and len(v) == 2 and all(_is_num(x) for x in v)
          and self.lo <= v[0] <= v[1])
    return None if ok else f"must be {self.describe()}"

  def describe(self) -> str:
    return f"a (min, max) pair with {self.lo:g} <= min <= max"


@dataclasses.dataclass(frozen=True)
class Ints:
  """`n` integers >= lo, each meaning one of `names`."""
  names: tuple[str, ...]
  lo: int = 0

  def __call__(self, v) -> str | None:
    ok = (isinstance(v, (tuple, list)) and len(v) == len(self.names)
          and all(_is_int(x) and x >= self.lo for x in v))
    return None if ok else f"must be {self.describe()}"

  def describe(self) -> str:
    return f"{len(self.names)} integers >= {self.lo} ({', '.join(self.names)})"


@dataclasses.dataclass(frozen=True)
class Fractions:
  """Fractions >= 0, one per name, that sum to 1."""
  names: tuple[str, ...]

  def __call__(self, v) -> str | None:
    ok = (isinstance(v, (tuple, list)) and len(v) == len(self.names)
          and all(_is_num(x) and x >= 0 for x in v) and abs(sum(v) - 1) < 1e-6)
    return None if ok else f"must be {self.describe()}"

  def describe(self) -> str:
    return f"{len(self.names)} fractions ({', '.join(self.names)}) >= 0 that sum to 1"


# ------------------------------------------------------------------------ sections


@dataclasses.dataclass(frozen=True)
class Field:
  """One config field: its name, default, one-line meaning (units are in the name, as in
  `area_m`), and the check its value must pass. A `derived` field is filled in by jaxnav
  (e.g. from the dataset) and is not meant to be set by hand; `free_form` fields hold a
  table whose entries the section's checks verify (sim.actions)."""
  name: str
  default: Any
  doc: str
  check: Callable[[Any], str | None] | None = None
  derived: bool = False
  free_form: bool = False


@dataclasses.dataclass(frozen=True)
class Section:
  """A named group of fields (name "" for the top level), with the checks that span fields:
  each `checks` function takes the whole config and returns error lines."""
  name: str
  doc: str
  fields: tuple[Field, ...]
  checks: tuple[Callable[[Any], list[str]], ...] = ()

  def __post_init__(self):
    names = [f.name for f in self.fields]
    if len(set(names)) != len(names):
      raise ValueError(f"section '{self.name}' declares a field twice: {names}")

  def field(self, name: str) -> Field:
    return next(f for f in self.fields if f.name == name)

  def path(self, name: str) -> str:
    return f"{self.name}.{name}" if self.name else name

  def defaults(self) -> dict[str, Any]:
    """{field: default} (a free-form table as a ConfigDict)."""
    out = {}
    for f in self.fields:
      value = f.default() if callable(f.default) else f.default
      out[f.name] = value
    return out

  def values(self, cfg) -> dict[str, Any]:
    """This section's {field: value} of cfg (the top level for name "")."""
    node = cfg if not self.name else cfg[self.name]
    return {f.name: node[f.name] for f in self.fields if f.name in node}


def defaults(sections: Sequence[Section]) -> ml_collections.ConfigDict:
  """The ConfigDict of every field of `sections` at its default."""
  c = ml_collections.ConfigDict()
  for s in sections:
    values = s.defaults()
    if s.name:
      c[s.name] = ml_collections.ConfigDict(values)
    else:
      for k, v in values.items():
        c[k] = v
  return c


def _nearest(name: str, known: Sequence[str]) -> str:
  near = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
  return f" (did you mean '{near[0]}'?)" if near else ""


def _known_paths(sections: Sequence[Section]) -> list[str]:
  return [s.path(f.name) for s in sections for f in s.fields]


def validate(cfg, sections: Sequence[Section], complete: bool = False, checks=None):
  """Raises ConfigError listing every bad field of the `sections` present in cfg; returns cfg.

  Unknown fields (with the nearest known name), missing fields, values their check refuses,
  then the sections' cross-field checks. complete: cfg must hold these sections and nothing
  else (an unknown top-level name is an error too); otherwise only the sections present are
  checked (a stage validates what it reads). checks: the sections whose cross-field checks
  run (default: all of `sections`; a command that reads only some of them runs theirs).
  """
  errors: list[str] = []
  known = _known_paths(sections)
  by_name = {s.name: s for s in sections}
  top = {f.name for s in sections if not s.name for f in s.fields}
  if complete:
    for key in cfg.keys():
      if key not in by_name and key not in top:
        errors.append(f"unknown config field '{key}'{_nearest(key, list(by_name) + sorted(top))}")
  present = []
  for s in sections:
    if s.name and s.name not in cfg:
      if complete:
        errors.append(f"the config has no '{s.name}' section")
      continue
    node = cfg if not s.name else cfg[s.name]
    if s.name and not isinstance(node, (ml_collections.ConfigDict, dict)):
      errors.append(f"'{s.name}' must be a section of fields, got {node!r}")
      continue
    present.append(s)
    if s.name:
      names = {f.name for f in s.fields}
      for key in node.keys():
        if key not in names:
          errors.append(f"unknown config field '{s.name}.{key}'{_nearest(f'{s.name}.{key}', known)}")
    for f in s.fields:
      if f.name not in node:
        if s.name or complete:
          errors.append(f"the config lacks the field '{s.path(f.name)}'")
        continue
      problem = f.check(node[f.name]) if f.check is not None else None
      if problem:
        errors.append(f"{s.path(f.name)} = {node[f.name]!r}: {problem}")
  if not errors:    # cross-field checks assume well-typed fields
    for s in present:
      if checks is not None and s not in checks:
        continue
      for check in s.checks:
        errors.extend(check(cfg))
  if errors:
    raise ConfigError("invalid config:\n  " + "\n  ".join(errors))
  return cfg


def override(cfg: ml_collections.ConfigDict, overrides: dict[str, Any],
             sections: Sequence[Section], what: str = "override") -> ml_collections.ConfigDict:
  """A copy of cfg with each {dotted.field: value} set (the names `--config.x.y=v` uses);
  an unknown field or a value of the wrong type is a ConfigError naming it."""
  out = ml_collections.ConfigDict(cfg.to_dict())
  known = _known_paths(sections)
  for key, value in overrides.items():
    *parents, leaf = key.split(".")
    node = out
    for p in parents:
      if p not in node or not isinstance(node[p], ml_collections.ConfigDict):
        raise ConfigError(f"{what} '{key}': no config section '{p}'{_nearest(key, known)}")
      node = node[p]
    if leaf not in node:
      raise ConfigError(f"{what} '{key}': unknown config field{_nearest(key, known)}")
    try:
      node[leaf] = value
    except (TypeError, ValueError) as e:
      raise ConfigError(f"{what} '{key}={value!r}': {e}") from e
  return out


def describe(sections: Sequence[Section]) -> str:
  """The documented field list: one markdown table per section."""
  def fmt(v):
    if isinstance(v, ml_collections.ConfigDict):
      return "(table)"
    return repr(tuple(v)) if isinstance(v, list) else repr(v)
  lines = []
  for s in sections:
    lines += [f"## `{s.name or '(top level)'}`: {s.doc}", "",
              "| field | default | allowed | meaning |", "|---|---|---|---|"]
    for f in s.fields:
      default = f.default() if callable(f.default) else f.default
      allowed = "set by jaxnav" if f.derived else (f.check.describe() if hasattr(f.check, "describe") else "")
      lines.append(f"| `{s.path(f.name)}` | `{fmt(default)}` | {allowed} | {f.doc} |")
    lines.append("")
  return "\n".join(lines)


# ------------------------------------------------------------------------ saved configs


def _plain(cfg) -> dict:
  return cfg.to_dict() if isinstance(cfg, ml_collections.ConfigDict) else dict(cfg)


def dump(cfg, names: Sequence[str] | None = None) -> str:
  """Canonical JSON of cfg (or of its top-level entries `names`), with the layout version:
  what runs and datasets save, and compare a rerun's config against."""
  d = _plain(cfg)
  if names is not None:
    d = {k: d[k] for k in names if k in d}
  return json.dumps({VERSION_KEY: CONFIG_VERSION, **d}, sort_keys=True, indent=1, default=list)


def _tuples(x):
  if isinstance(x, dict):
    return {k: _tuples(v) for k, v in x.items()}
  if isinstance(x, list):
    return tuple(_tuples(v) for v in x)
  return x


def migrate(saved: dict, where: str = "the saved config") -> dict:
  """A saved config dict brought to CONFIG_VERSION (the version key removed); ConfigError
  for one written by a newer jaxnav."""
  saved = json.loads(json.dumps(saved))
  version = saved.pop(VERSION_KEY, 0)
  if not _is_int(version) or version > CONFIG_VERSION:
    raise ConfigError(f"{where} has config layout version {version!r}, newer than this "
                      f"jaxnav's {CONFIG_VERSION}; update jaxnav to read it")
  for v in range(version, CONFIG_VERSION):
    saved = MIGRATIONS[v](saved)
  return saved


def same_saved(saved: dict, other: dict, where: str = "the saved config") -> bool:
  """Whether two saved configs (dicts as `dump` writes them, of any layout versions) say the
  same, each brought to CONFIG_VERSION first: a file saved before the layout grew still
  equals the same config saved today."""
  return migrate(saved, where) == migrate(other)


def load(text: str, where: str = "the saved config") -> ml_collections.ConfigDict:
  """A config saved with `dump` as a ConfigDict (lists back to tuples), migrated."""
  return ml_collections.ConfigDict(_tuples(migrate(json.loads(text), where)))


def differences(a, b) -> list[str]:
  """Dotted fields whose values differ between two configs (missing on one side included)."""
  def flat(d, prefix=""):
    out = {}
    for k, v in d.items():
      if isinstance(v, dict):
        out.update(flat(v, f"{prefix}{k}."))
      else:
        out[f"{prefix}{k}"] = v
    return out
  fa = flat(json.loads(json.dumps(_plain(a), default=list)))
  fb = flat(json.loads(json.dumps(_plain(b), default=list)))
  return sorted(k for k in set(fa) | set(fb) if fa.get(k, "<missing>") != fb.get(k, "<missing>"))


def spec_class(section: Section, name: str):
  """A frozen (hashable) dataclass with the section's fields, for code that wants the values
  as static attributes (a Flax module's config)."""
  return dataclasses.make_dataclass(
      name, [(f.name, Any, dataclasses.field(default=f.default)) for f in section.fields],
      frozen=True)
