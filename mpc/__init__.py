"""Controllers, closed-loop simulation, studies, reports and the ``speedmpc`` command line."""
