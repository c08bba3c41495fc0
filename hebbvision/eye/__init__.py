"""The compound eye, front to back: its map (``Eye``: receptor directions, acceptance, neighbours), the
registry of eyes and their file formats, the discrete operators on the sphere, faults of a true eye,
the optics (acceptance sub-rays for the renderer) and the photoreceptors (lighting, adaptation, the
temporal filter, 8-bit quantization, noise)."""
