"""Numerics of the child-model identification and validation (paper §4, eq. 7): no I/O.

Modules, by topic:

* :mod:`.space`: parameter spaces (search coordinates to SI), grid axes, bounds;
* :mod:`.search`: the exhaustive grid, the population (global) search, the local
  refinement (mapped in this process by default: :data:`pipeline.parallel.INPROCESS`);
* :mod:`.cost`: eq. 7 on the batched kernel (:class:`KernelCost`), on already tared
  measured samples (the tare is the archive view's), and across trials in one call
  (:func:`rss_across`);
* :mod:`.lockstep`: many refinements side by side (:func:`refine_together`: the
  repetitions' searches, one kernel call a round);
* :mod:`.uncertainty`: the spread of repetitions and a local (Hessian) covariance;
* :mod:`.posterior`: the MCMC posterior (emcee) on the identification trial, its
  intervals and not-identifiable flags;
* :mod:`.problem`: the identification problem (:class:`Problem`, :class:`MeasuredTrial`)
  and :func:`identify_problem`, the repetitions, the fitted curve;
* :mod:`.validation`: the validation on every height (simulated cases, NRMSE, ranges).

Settings come from :class:`pipeline.config.IdentifyConfig` and
:class:`pipeline.config.ValidateConfig`; these functions have no defaults of their own for
them. Every public name is importable from this package.
"""

from __future__ import annotations

from .cost import KernelCost, rss_across, scalar_cost
from .lockstep import refine_together
from .problem import (CURVE_STEP_S, DE_TOL, MODELS, SIM_DURATION_S, BilinearRepetition,
                      LinearRepetition, MeasuredTrial, Polish, Problem, call, cost_for,
                      fitted_curve, identify_problem, linear_axes, make_body, make_plate,
                      refine_both, refine_each, refine_repetitions, relative_maxima)
from .search import (Evaluator, GridChunk, GridResult, Mapper, PopulationRun, RefineResult,
                     chunk_bounds, grid_points, grid_search, initial_simplex,
                     population_search, refine)
from .space import (AT_BOUND_FRAC, BILINEAR_NAMES, LINEAR_NAMES, ParameterSpace, at_bounds,
                    bilinear_space, grid_axis, linear_space, modal_to_physical, space_of)
from .posterior import (NOT_IDENTIFIABLE_FRAC, intervals, likelihood_sd,
                        parameter_posterior, sample_posterior, start_scale)
from .uncertainty import local_curvature, spread
from .validation import (COUPLINGS, PAPER, compare_models, interaction_study, kernel_case,
                         nrmse, paper_si, pct, ranges, ratio_range, simulate_case)

__all__ = [
    # space
    "LINEAR_NAMES", "BILINEAR_NAMES", "ParameterSpace", "modal_to_physical", "linear_space",
    "bilinear_space", "space_of", "grid_axis", "at_bounds", "AT_BOUND_FRAC",
    # search
    "Evaluator", "Mapper", "chunk_bounds", "grid_points", "GridChunk",
    "GridResult", "grid_search", "RefineResult", "refine", "initial_simplex", "PopulationRun",
    "population_search",
    # uncertainty
    "spread", "local_curvature",
    # posterior
    "NOT_IDENTIFIABLE_FRAC", "likelihood_sd", "start_scale", "sample_posterior",
    "intervals", "parameter_posterior",
    # cost
    "KernelCost", "scalar_cost", "rss_across",
    # lockstep
    "refine_together",
    # problem
    "MODELS", "DE_TOL", "SIM_DURATION_S", "CURVE_STEP_S", "MeasuredTrial", "Problem",
    "cost_for", "linear_axes", "refine_both", "LinearRepetition", "BilinearRepetition",
    "refine_each", "refine_repetitions",
    "Polish", "call", "make_body", "make_plate", "relative_maxima", "fitted_curve",
    "identify_problem",
    # validation
    "COUPLINGS", "PAPER", "nrmse", "pct", "simulate_case", "kernel_case", "paper_si",
    "compare_models", "ratio_range", "ranges", "interaction_study",
]
