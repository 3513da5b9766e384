# Kendall et al.: learnable log-variances s_i, total = sum exp(-s_i) w_i L_i + s_i.
name: uncertainty
