"""difftrans: differentiable real-time subsurface-scattering tricks fitted to Mitsuba 3."""
__version__ = "0.1.0"
