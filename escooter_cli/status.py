"""A run's status in the tables (``status`` of summary.csv and runs.csv): it kept its
balance, it fell, or it was not computed (the integration gave non-finite values)."""

STATUS_OK, STATUS_FELL, STATUS_NOT_COMPUTED = "ok", "fell", "not computed"
