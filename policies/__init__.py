"""bgloco.policies"""
