"""
Run an agent trained with ``python -m sb3_forger.zoo.train``: ``python -m sb3_forger.zoo.enjoy --algo forger_dqn
--env LunarLander-v2 -f logs``.

This registers the ``forger_dqn`` and ``dqfd`` algorithms (:func:`sb3_forger.zoo.register_zoo`) and runs rl_zoo3's
own ``enjoy()`` with the command line untouched (``--exp-id``, ``--load-best``, ``--load-checkpoint``, ``-n``,
``--no-render``, ``--deterministic``, ...). Playing needs no demonstrations. See ``docs/zoo.md``.
"""

from typing import List, Optional

__all__ = ["main"]


def main(argv: Optional[List[str]] = None) -> None:
    """
    Run rl_zoo3's enjoy script with ForgERDQN registered.

    :param argv: Command-line arguments without the program name (default: ``sys.argv[1:]``).
    """
    import rl_zoo3.enjoy

    from sb3_forger.zoo import run_zoo_script

    run_zoo_script(rl_zoo3.enjoy.enjoy, argv, "sb3_forger.zoo.enjoy")


if __name__ == "__main__":
    main()
