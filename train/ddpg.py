"""python -m train.ddpg: train the VkHex gait policy with DDPG. See --help."""

from vkhex.learn import experiment


def main(argv: list[str] | None = None) -> None:
    experiment.run("ddpg", argv)


if __name__ == "__main__":
    main()
