# CI profile (`--env ci`): the report of the experiments above and the sweep (no qualitative run in the profile);
# the experiments are those the profile runs (registered with ci=True), so a new one leaves its baseline as it is.
report:
  experiments: ${experiments:ci_report}
  qualitative: false
