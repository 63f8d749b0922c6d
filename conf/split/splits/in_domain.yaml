# Recordings that name no operator, object or scene (imported data): only the in-domain question.
split_in_domain: {holdout_unit: episode, test_fraction: 0.25}
