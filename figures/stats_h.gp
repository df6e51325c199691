peak_mean = 0.2997
peak_sd = 0.0353
stored_mean = 0.9998
stored_sd = 0.0004
