# CI profile (`--env ci`): the report of the experiments above and the sweep (no qualitative run in the profile).
report:
  qualitative: false
