"""Agent interface (``abstract_agent``, ``abstract_builders``, NAVSIM v2 semantics) and baseline agents.

Import agents from their modules; this package imports nothing so that baseline modules can be added freely.
Code meant to run both here and inside a real NAVSIM install should import the interface from
``navsim_ext.compat``.
"""
