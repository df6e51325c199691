# least-squares slopes of log(iterations) and log(ms) over log(pixels)
slope_iter_paper = 0.9312
slope_samples_paper = 0.9245
slope_iter_backtrace = 0.8143
slope_time_backtrace = 0.5588
slope_time_paper = 1.1428
slope_time_analytic = 1.0973
slope_time_march = 1.1585
slope_time_constgrid_aimed = 1.1848
slope_time_iterative_aimed = 0.9551
slope_time_hybrid = 0.6750
