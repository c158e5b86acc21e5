"""bgloco.sim_harness"""
