# least-squares slopes of log(iterations) and log(ms) over log(pixels)
slope_iter_paper = 0.9312
slope_samples_paper = 0.9245
slope_iter_backtrace = 0.8246
slope_time_backtrace = 0.7621
slope_time_paper = 0.9305
slope_time_analytic = 1.1454
slope_time_march = 1.2319
slope_time_constgrid = NaN
slope_time_iterative = NaN
slope_time_hybrid = 0.5387
