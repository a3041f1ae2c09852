"""Gymnasium environments as dwl domains (extra ``envs``), and experts of known quality for the standard ones."""
