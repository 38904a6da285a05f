"""`colonmatch run`: registered when its stage lands."""
