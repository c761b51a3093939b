"""Figures (matplotlib); the Meshcat viewer comes later."""
