"""`python -m rgb2cad ...` (and `torchrun -m rgb2cad train ...`): the command line."""

from rgb2cad.cli import main

if __name__ == "__main__":
    main()
