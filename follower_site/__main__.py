"""python -m follower_site: the follower site process (see teleop.site.loop)."""

from teleop.errors import leave
from teleop.site.loop import site_main


def main(argv: list[str] | None = None) -> int:
    return site_main("follower", argv)


if __name__ == "__main__":
    leave(main())
