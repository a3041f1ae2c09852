"""The paper's experiments and the studies built on them: evaluation conditions, relearning, scenarios with a known answer, claims, statistics and weighting methods of the literature."""
