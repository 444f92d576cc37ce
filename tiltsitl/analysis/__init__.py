"""A flight in, judgement out: the .tlog reader, metrics, figures and the summary table."""
