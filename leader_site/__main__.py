"""python -m leader_site: the leader site process (see teleop.site.loop)."""

import gc


def main(argv: list[str] | None = None) -> int:
    from teleop.site.loop import site_main

    return site_main("leader", argv)


if __name__ == "__main__":
    gc.disable()   # before the imports: teleop.errors.started
    from teleop.errors import leave

    leave(main())
