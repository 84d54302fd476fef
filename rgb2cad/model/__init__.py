"""Networks, losses and training of the quadruplet network (docs/method.md)."""
