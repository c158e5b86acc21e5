"""bgloco.daemon"""
