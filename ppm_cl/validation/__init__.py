"""Independent references for checking ppm-cl, kept out of the rendering path: closed forms of
the analytic scenes (:mod:`.closed_form`), the Mitsuba 3 exporter and reference renders
(:mod:`.mitsuba`), and the bookkeeping that scores the bound and its flags against a reference
(:mod:`.diagnostics`). Nothing in the renderer imports this package."""
