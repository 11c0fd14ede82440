"""Workflows over several stages: ``run`` (the whole pipeline), ``verify`` (re-derive an
archive from its raw inputs) and ``diagnose_check`` (injection-recovery of the diagnosis).
"""
