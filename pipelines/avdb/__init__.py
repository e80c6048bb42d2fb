"""The AVD benchmark's definitions, shared by one episode and a whole evaluation: which images count as
success (the success set — not to be confused with docking's destination pose), the benchmark files
that list them, and the metrics (SR, APL, ASPPL)."""
