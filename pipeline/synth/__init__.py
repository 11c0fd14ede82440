"""The synthetic lab-session generator (``pipeline synth``).

Own continuous-time dynamics (:mod:`.dynamics`, RK4 at 1 us with exact contact events),
never :mod:`pipeline.model`: synthetic data must come from a more detailed model than the
one the pipeline fits. See :mod:`.session` for what is written and :mod:`.effects` for the
switchable effects.
"""

from .effects import EFFECTS, PRESETS, SAMPLE_EFFECTS, resolve
from .session import (DEFAULT_REPETITIONS, DEFAULT_TESTS, GENERATOR_VERSION, MARKERS,
                      SMALL_REPETITIONS, SynthConfig, generate, summary)

__all__ = ["EFFECTS", "PRESETS", "SAMPLE_EFFECTS", "resolve", "DEFAULT_REPETITIONS",
           "DEFAULT_TESTS", "GENERATOR_VERSION", "MARKERS", "SMALL_REPETITIONS", "SynthConfig",
           "generate", "summary"]
