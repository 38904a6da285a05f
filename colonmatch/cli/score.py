"""`colonmatch score`: registered when its stage lands."""
