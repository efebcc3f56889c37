# Resampling weights tempered, exp(-score / 10): see docs/estimator.md, "The global search".
resample_temperature: 10.0
