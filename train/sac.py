"""python -m train.sac: train the VkHex gait policy with SAC. See --help."""

from vkhex.learn import cli


def main(argv: list[str] | None = None) -> None:
    cli.run("sac", argv)


if __name__ == "__main__":
    main()
