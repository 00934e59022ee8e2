"""The `camera` and `sensor` config sections: what the drone sees, a forward depth camera on its
nose (and, where asked, a ring of range cameras), and the depth sensor a noisy frame imitates."""

from jaxnav.render.raycast import DEFAULT_CANDIDATES, TYPES
from jaxnav.render.ring import RING_CANDIDATES
from jaxnav.schema import POSITIVE, PROBABILITY, Choice, Field, Int, Ints, Num, Section

CAMERA = Section("camera", "what the drone sees: a forward z-depth camera on its nose", (
    Field("width", 64, "pixels", Int(1)),
    Field("height", 64, "pixels", Int(1)),
    Field("fovy_deg", 60.0, "vertical field of view", Num(0, 180, open_lo=True, open_hi=True)),
    Field("max_range_m", 12.0, "no return beyond this (stored as 0 mm)", POSITIVE),
    Field("candidates", DEFAULT_CANDIDATES, "culled geoms kept per frame and type (max in view "
          "over 3,208 default frames: 16, 25, 22, 14)", Ints(TYPES)),
    Field("ring_pixels", 0, "a ring of range cameras besides (render/ring.py): four views of this "
          "many pixels square and 90 degrees, facing forward, left, back and right, whose "
          "clearance each way the rules and the model read (0: no ring)", Int(0)),
    Field("ring_candidates", RING_CANDIDATES, "culled geoms kept per ring view and type: its 90 "
          "degree views see more at once than the camera", Ints(TYPES)),
    Field("ring_range_m", 5.0, "the ring sees up to this far, and reports its clearance up to it",
          POSITIVE),
    Field("ring_directions", 4, "headings of the ring's clearance, evenly around from straight "
          "ahead: 4 (forward, left, back, right), or 8 or 16 with those between (the rules read "
          "the four)", Choice(4, 8, 16)),
))

SENSOR = Section("sensor", "the depth sensor a noisy frame imitates (render/noise.py); used where "
                 "data.sensor_noise, train.sensor_noise or `fly --sensor` ask for it", (
    Field("model", "stereo", '"stereo": error ~ z**2; "tof": error ~ z; "none": ideal',
          Choice("none", "stereo", "tof")),
    Field("std_at_1m_m", 0.01, "depth error std at 1 m (stereo: 4 cm at 2 m, a RealSense D435's)",
          Num(0)),
    Field("quantum_at_1m_m", 0.002, "depth step at 1 m, growing as the error does (0: none)",
          Num(0)),
    Field("edge_jump_m", 0.5, "a pixel whose 3x3 neighbourhood spans more depth than this is an "
          "edge", POSITIVE),
    Field("edge_dropout", 0.5, "... and loses its return with this probability (flying pixels)",
          PROBABILITY),
    Field("far_dropout", 0.5, "returns beyond half the range are lost with a probability rising "
          "to this at camera.max_range_m", PROBABILITY),
))

