"""The coverage bands the criteria studies mark their figures against.

Coverage in %: per axis within 1 and 2 sigma and the position gate of a snapshot fix's range
bin (a consistent estimate: 68.3, 95.4 and 95 %, each with the sampling band chosen for a
seed's 25 trials); a track's full-pose gate share overall and per category.
"""

BANDS = {"within_1sigma": (65.3, 71.3), "within_2sigma": (93.4, 97.4),
         "gate": (93.0, 97.0), "track_all": (93.5, 96.5),
         "track_category": (92.0, 100.0)}
