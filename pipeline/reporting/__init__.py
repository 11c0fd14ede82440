"""Reading archives for people: figures, Markdown and the HTML report.

Modules here read archives (through :class:`pipeline.stages._common.ArchiveView` for
trials) and write files; no stage imports them. Only :mod:`pipeline.workflows` and
:mod:`pipeline.cli` do. Every figure goes through :mod:`.plotting` (one backend setup, one
atomic save).
"""
