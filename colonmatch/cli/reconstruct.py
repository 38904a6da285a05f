"""`colonmatch reconstruct`: registered when its stage lands."""
