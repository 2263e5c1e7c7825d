"""The control cascade (SPEC §5–6): APF, reference generator, position loop, adaptive FTC,
allocation. Pure math, no I/O."""
