"""`colonmatch view`: registered when its stage lands."""
