"""Plan stage: ScLERP + RMRC joint plans with SEW self-motion (sclerp_sew) and its baseline."""
