"""python -m train.td3: train the VkHex gait policy with TD3. See --help."""

from vkhex.learn import cli


def main(argv: list[str] | None = None) -> None:
    cli.run("td3", argv)


if __name__ == "__main__":
    main()
