"""The `scene` config section: what the world is, a procedural disaster site of 540 objects."""

from jaxnav.schema import POSITIVE, PROBABILITY, Bool, Field, Int, MinMax, Num, Section

COUNT = Int(0)

SCENE = Section("scene", "what the world is: a procedural disaster site (540 objects, birds included)", (
    Field("area_m", 50.0, "square side of the site, centred on the origin", POSITIVE),
    Field("num_trees", 70, "standing trees: trunk capsule + canopy ellipsoid each", COUNT),
    Field("num_fallen_trees", 20, "capsules lying on the ground", COUNT),
    Field("num_rocks", 100, "half boxes, half ellipsoids", COUNT),
    Field("num_rubble", 60, "boxes of any orientation", COUNT),
    Field("num_bushes", 100, "spheres on the ground", COUNT),
    Field("num_foliage", 100, "ellipsoids at trunk height (hanging branches)", COUNT),
    Field("num_birds", 20, "mocap spheres flying random smooth paths", COUNT),
    Field("tilted_tree_fraction", 0.25, "of standing trees, tilted 10-35 deg", PROBABILITY),
    Field("bird_speed_mps", (1.5, 4.5), "bird speed ~ U(min, max)", MinMax(0)),
    Field("bird_turn_rate_dps", 90.0, "std of the random-walk heading rate", Num(0)),
    Field("bird_height_m", (1.0, 6.0), "height band the birds keep to", MinMax(0)),
    Field("bird_crossing_fraction", 0.4, "birds launched across the drone's path", PROBABILITY),
    Field("victim_distance_m", (13.0, 20.0), "start-to-victim distance, beyond the 12 m camera "
          "range", MinMax(0)),
    Field("victim_height_m", (0.0, 3.0), "victim height above the ground ~ U(min, max) (on "
          "debris heaps)", MinMax(0)),
    Field("victims_per_episode", 4, "a reached victim is replaced by the next", Int(1)),
    Field("keepout_m", 2.0, "free radius around the start and every victim", Num(0)),
    Field("birds_keep_out", True, "no bird starts within keepout_m of the start either", Bool()),
))
