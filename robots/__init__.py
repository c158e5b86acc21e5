"""bgloco.robots"""
