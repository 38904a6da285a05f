"""`colonmatch ctc`: registered when its stage lands."""
