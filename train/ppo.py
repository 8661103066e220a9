"""python -m train.ppo: train the VkHex gait policy with PPO. See --help."""

from vkhex.learn import cli


def main(argv: list[str] | None = None) -> None:
    cli.run("ppo", argv)


if __name__ == "__main__":
    main()
