"""The `model` config section: DroneActionNet's architecture and its input contract, saved with it."""

from jaxnav.schema import POSITIVE, Bool, Choice, Field, Int, Num, Section, spec_class

BACKBONES = ("small_cnn", "mobilenet_v3_small")
NORMS = ("group", "none")
DTYPES = ("float32", "bfloat16")
FEATURE_STRIDES = (8, 16)
READOUTS = ("mean", "profiles", "flatten")

MODEL = Section("model", "what learns: DroneActionNet (CNN per frame -> ConvLSTM -> head), and "
                "how it reads its inputs", (
    Field("backbone", "small_cnn", "per-frame CNN", Choice(*BACKBONES)),
    Field("width", 1.0, "channel multiplier of the backbone", POSITIVE),
    Field("feature_stride", 8, "backbone output stride (64x64 -> 8x8 or 4x4)", Choice(*FEATURE_STRIDES)),
    Field("coord_channels", False, "also feed pixel coordinates x, y and depth * x, depth * y "
          "(CoordConv)", Bool()),
    Field("norm", "group", "GroupNorm or none (no BatchNorm: train == eval == streaming)",
          Choice(*NORMS)),
    Field("convlstm_features", 64, "hidden and cell channels", Int(1)),
    Field("convlstm_kernel", 3, "ConvLSTM kernel size (odd: 'SAME' padding)", Int(1, odd=True)),
    Field("peepholes", False, "Shi et al. peepholes (their weights depend on the feature-map size)",
          Bool()),
    Field("forget_bias", 1.0, "added to the forget-gate pre-activation", Num()),
    Field("victim_embed_dim", 32, "embedding of the victim vector", Int(1)),
    Field("victim_change", False, "also embed the victim vector's change between the window's "
          "last two frames (needs train.seq_len >= 2)", Bool()),
    Field("prev_action_embed_dim", 0, "embedding of the action flown last (0: not an input)", Int(0)),
    Field("odometry_embed_dim", 0, "embedding of the drone's velocity and turn rate (0: not an "
          "input)", Int(0)),
    Field("memory_frames", 0, "remember the returns of this many frames (the current one "
          "included) as world points carried by the drone's pose, and embed how far it can fly "
          "level in each of memory_directions headings (render/memory.py; 0: not an input)", Int(0)),
    Field("memory_block", 4, "each block x block pixels of a frame adds its nearest return", Int(1)),
    Field("memory_directions", 4, "headings of the remembered clearance, from straight ahead "
          "counterclockwise (a multiple of 4: forward, left, backward, right, ...)", Int(4)),
    Field("memory_radius_m", 0.75, "radius of the tube each heading tests (the rules' tube: the "
          "drone's collision radius and the expert's free margin)", POSITIVE),
    Field("memory_range_m", 5.0, "clearance is reported up to this, and divided by it (the "
          "ring's too)", POSITIVE),
    Field("memory_embed_dim", 16, "embedding of the clearance (remembered, the ring's, or the "
          "nearer of the two each way)", Int(1)),
    Field("clearance_change", False, "also embed the clearance's change between the window's "
          "last two frames: what closes in beside and behind the drone, a bird or the drone's "
          "own motion (needs train.seq_len >= 2 and a clearance input)", Bool()),
    Field("ego_motion", False, "the clearance's change (clearance_change) less what the "
          "drone's own level velocity explains in each heading where something is seen in both "
          "frames: what is left moves by itself, a bird (needs clearance_change)", Bool()),
    Field("ring", 0, "headings of the clearance of the drone's ring of range cameras the model "
          "embeds (render/ring.py; 0: none): set from the dataset, whose camera records "
          "ring_pixels > 0 and ring_directions", Int(0), derived=True),
    Field("readout", "mean", 'how the last hidden state (h, w, F) reaches the head: "mean" over '
          'the map (the paper\'s; where a feature is, only the borders tell); "profiles": its '
          'means over the rows and over the columns, side by side (where across and where up); '
          '"flatten": every cell', Choice(*READOUTS)),
    Field("head_hidden", 128, "hidden units of the action head", Int(1)),
    Field("bird_headings", 0, "an auxiliary head on the action head's hidden layer predicts how "
          "near the nearest bird is in this many headings around the drone, learned from the "
          "recorded birds (train.bird_aux_weight) and never flown (0: none; 8 flew 2.3 +- 2.0 points "
          "lower over the rules: results.md, \"Closed loop\", a head that learns where the "
          "birds are)", Choice(0, 4, 8, 16)),
    Field("dropout", 0.1, "on the fused vector and the head's hidden layer, in training only",
          Num(0, 1, open_hi=True)),
    Field("dtype", "float32", "compute dtype; the parameters stay float32", Choice(*DTYPES)),
    Field("num_actions", 9, "action logits (the paper's nine)", Int(1), derived=True),
    # the input contract: how raw sensor values become the network's inputs
    Field("depth_max_m", 12.0, "z-depth (mm / 1000) is divided by this and clipped to [0, 1]; "
          "no return (0) reads as 1 (the dataset's camera.max_range_m)", POSITIVE, derived=True),
    Field("victim_scale_m", 20.0, "the victim vector (m) is divided by this (a victim 20 m away "
          "has unit distance)", POSITIVE),
    Field("odometry_scale", 2.0, "velocity (m/s) and turn rate (rad/s) are divided by this", POSITIVE),
    Field("frame_dt_s", 0.1, "seconds between a window's frames (the dataset's sim.control_dt_s)",
          POSITIVE, derived=True),
    Field("victim_change_gain", 10.0, "the victim vector's change per frame (and the "
          "clearance's, with clearance_change) is multiplied by this before scaling (at 10 "
          "frames/s: the rate per second)", POSITIVE),
))

# The model's config as a hashable value (DroneActionNet's one attribute).
ModelSpec = spec_class(MODEL, "ModelSpec")
