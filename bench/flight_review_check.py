"""Flight Review's own loading and plotting code on one of our ULogs, outside its web server (a manual check,
not part of the suite: Flight Review is a web application, not a package on the registries).

    python -m bench.flight_review_check FLIGHT_REVIEW/app/plot_app FILE.ulg

run with a Python that has Flight Review's requirements (its app/requirements.txt: bokeh, pyulog, scipy,
pycryptodome, pyfftw, simplekml, ...). It does what its ``main.py`` does for one log: ``helper.load_ulog_file``,
``PX4ULog.add_roll_pitch_yaw``, ``configured_plots.generate_plots``; the only piece of a web session the
plots read, the request's User-Agent, is an empty one here. Prints the titles of the plots it made.
"""

from __future__ import annotations

import os
import sys
import types


def main(argv: list[str] | None = None) -> int:
    app, path = (argv if argv is not None else sys.argv[1:])[:2]
    path = os.path.abspath(path)
    sys.path.insert(0, app)
    os.chdir(app)   # its config reads its .ini beside the app
    import configured_plots  # noqa: PLC0415 - Flight Review's, from ``app``
    from db_entry import DBData  # noqa: PLC0415
    from helper import load_ulog_file, set_log_id_is_filename  # noqa: PLC0415
    from pyulog.px4 import PX4ULog  # noqa: PLC0415

    set_log_id_is_filename(True)   # its local mode: the log id is a file name
    doc = configured_plots.curdoc()

    class Doc:   # the document, with an empty web request
        session_context = types.SimpleNamespace(request=types.SimpleNamespace(headers={}))

        def __getattr__(self, name):
            return getattr(doc, name)

    configured_plots.curdoc = Doc
    ulog = load_ulog_file(path)
    px4 = PX4ULog(ulog)
    px4.add_roll_pitch_yaw()
    plots = configured_plots.generate_plots(ulog, px4, DBData(), None, "", "")
    titles = [d.get("title") for d in doc.template_variables.get("plots", []) if isinstance(d, dict)]
    print(f"{len(plots)} plots: {', '.join(str(t) for t in titles)}")
    return 0 if titles else 1


if __name__ == "__main__":
    sys.exit(main())
