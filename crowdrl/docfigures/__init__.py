"""Scripts that draw the figures of docs/ (reward shapes, training curves) from the library."""
