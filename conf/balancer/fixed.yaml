# The loss's own weights (alpha..delta, or theta and 1 - theta).
name: fixed
