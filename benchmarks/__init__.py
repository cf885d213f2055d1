"""`make bench`: figures beside the paper's (Martin & Popescu, Pentium 4, 2004)."""
