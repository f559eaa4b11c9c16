"""One pure function module per PDM sub-score (NAVSIM ``PDMScorer._calculate_*``)."""
