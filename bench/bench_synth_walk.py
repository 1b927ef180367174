"""``python -m bench synth_walk``: ``synth --preset walk --small`` through each dev IFC (bench_synth.walk)."""

from bench.bench_synth import walk


def main():
    walk()


if __name__ == "__main__":
    main()
