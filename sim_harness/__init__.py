"""bgloco.sim_harness: MuJoCo hardware emulation.

Modules (import what you need; nothing heavy is imported here):

- `courses`: terrain courses (pure numpy; shared with the 2D training world);
  shipped course files in `sim_harness/courses/` (docs/courses.md)
- `scene`: robot MJCF + terrain boxes (+ payload) as one MuJoCo model
- `devices`: emulated joint encoders, IMU, perception height map (seeded)
- `emulator`: physics + motor firmware + devices + judge, no transport
- `judge`: success / failure with its reason / distance
- `harness`: the `bgloco harness` process on LCM (docs/sim_protocol.md)
- `hold_responder`: a stand-in daemon holding the nominal pose (tests, speed checks)
- `video`: offscreen video of a run
"""
