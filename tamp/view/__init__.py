"""A browser viewer (viser) of plans, build reports, replay files and live builds: ``python -m tamp.view``.

:mod:`tamp.view.data` reads the files and gathers a live build (no browser
needed); :mod:`tamp.view.scene` draws them with viser; :mod:`tamp.view.html`
writes a self-contained page that plays them back offline;
:mod:`tamp.view.browser` takes screenshots through a headless Chromium;
:mod:`tamp.view.__main__` is the command line.  viser and playwright are the
optional extra ``view``.
"""
