"""`python -m tibki …`: the `tibki` command."""
from .run.cli import main

if __name__ == "__main__":  # Dask's spawned workers import this module again: only the command runs main
    main()
