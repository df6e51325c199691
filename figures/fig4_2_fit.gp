# least-squares slopes of log(iterations) and log(ms) over log(pixels)
slope_iter_paper = 0.9312
slope_samples_paper = 0.9245
slope_iter_backtrace = 0.8246
slope_time_backtrace = 0.6961
slope_time_paper = 0.8949
slope_time_analytic = 1.0315
slope_time_march = 1.1673
slope_time_constgrid_aimed = 1.1909
slope_time_iterative_aimed = 1.0473
slope_time_hybrid = 0.8630
