"""Run a module under cProfile in every thread: ``python -m handtrack_ros.tools.thread_profile
OUT MODULE [ARGS...]`` writes the merged statistics of the main thread and of every thread
started later (the serial reader of imu_driver and hand_composed, where their work is) to
OUT (a pstats file). ``python -m cProfile`` sees the main thread only, which in our nodes
waits in the executor.
"""
from __future__ import annotations

import cProfile
import pstats
import runpy
import sys
import threading

__all__ = ['main']


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2:
        print('usage: python -m handtrack_ros.tools.thread_profile OUT MODULE [ARGS...]',
              file=sys.stderr)
        return 2
    out, module, rest = argv[0], argv[1], argv[2:]
    profiles: list[cProfile.Profile] = []
    lock = threading.Lock()

    def start_in_thread(frame, event, arg) -> None:
        # the first profiling event of a new thread: a profiler of its own from here on
        sys.setprofile(None)
        p = cProfile.Profile()
        with lock:
            profiles.append(p)
        p.enable()

    threading.setprofile(start_in_thread)
    main_prof = cProfile.Profile()
    sys.argv = [module, *rest]
    code = 0
    main_prof.enable()
    try:
        runpy.run_module(module, run_name='__main__', alter_sys=True)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 0
    finally:
        main_prof.disable()
        threading.setprofile(None)
        with lock:
            others = list(profiles)
        stats = pstats.Stats(main_prof)
        for p in others:
            try:
                stats.add(p)
            except (TypeError, ValueError):      # a thread still inside a call: skip it
                pass
        stats.dump_stats(out)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
