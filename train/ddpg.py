"""python -m train.ddpg: train the VkHex gait policy with DDPG. See --help."""

from vkhex.learn import cli


def main(argv: list[str] | None = None) -> None:
    cli.run("ddpg", argv)


if __name__ == "__main__":
    main()
