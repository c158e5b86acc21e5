"""bgloco.policies: the BG-policy (2D world, trajectory optimisation, SAC/PPO
training, ONNX export, the shipped model). See policies/README.md.

Daemon-side (no torch): observation.build_observation, action.decode_action,
runtime.OnnxPolicy. torch is imported only by train.py and export.py.
"""
