"""Ground truth: Mitsuba 3 scene building and cached per-light volumetric path tracing."""

from .render import Truth, render_environment, render_light, render_truth, save_truth

__all__ = ["Truth", "render_truth", "render_light", "render_environment", "save_truth"]
