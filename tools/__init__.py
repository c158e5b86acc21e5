"""bgloco.tools"""
