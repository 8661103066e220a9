"""python -m train.sac: train the VkHex gait policy with SAC. See --help."""

from vkhex.learn import experiment


def main(argv: list[str] | None = None) -> None:
    experiment.run("sac", argv)


if __name__ == "__main__":
    main()
