"""vpm: a batched Taichi vortex particle model of a perching glider, with MPPI and TVLQR."""
