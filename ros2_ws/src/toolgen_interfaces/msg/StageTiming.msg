# Wall-clock time one stage of a request took.
# Stage names used by the planner: "validate", "g_reset", "g_path", "align_reset",
# "align_deltas", "score", "total".
string stage
float64 seconds   # wall-clock duration [s]
