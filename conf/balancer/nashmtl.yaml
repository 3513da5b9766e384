# Nash-MTL (Navon et al.), torchjd; needs cvxpy.
name: nashmtl
max_norm: 1.0
