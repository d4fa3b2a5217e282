"""Orchestration: the nodes run as processes (runner, launch plan), external controllers, conformance.

And scores of controllers, and the ``uaman`` command (cli).
"""
