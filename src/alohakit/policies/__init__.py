"""Policies: the ACT model, its presets, temporal ensembling and the Policy interface.

Submodules are imported where used (`alohakit.policies.act`, `.config`, `.act_policy`),
so importing this package stays cheap.
"""
