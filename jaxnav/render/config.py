"""The `camera` config section: what the drone sees, a forward depth camera on its nose."""

from jaxnav.render.raycast import DEFAULT_CANDIDATES, TYPES
from jaxnav.schema import POSITIVE, Field, Int, Ints, Num, Section

CAMERA = Section("camera", "what the drone sees: a forward z-depth camera on its nose", (
    Field("width", 64, "pixels", Int(1)),
    Field("height", 64, "pixels", Int(1)),
    Field("fovy_deg", 60.0, "vertical field of view", Num(0, 180, open_lo=True, open_hi=True)),
    Field("max_range_m", 12.0, "no return beyond this (stored as 0 mm)", POSITIVE),
    Field("candidates", DEFAULT_CANDIDATES, "culled geoms kept per frame and type (max in view "
          "over 3,208 default frames: 16, 25, 22, 14)", Ints(TYPES)),
))
