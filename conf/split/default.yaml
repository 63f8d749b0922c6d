seed: 13
splits:
  split_in_domain: {holdout_unit: episode, test_fraction: 0.25}
