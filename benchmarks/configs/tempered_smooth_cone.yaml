# Tempered resampling and the smooth friction-cone residual together: see docs/estimator.md, "The global search".
resample_temperature: 10.0
refine_cone: smooth
