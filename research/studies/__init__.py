"""The studies: the thesis' figures of chapter 4, the learning-quality study and the Lunar Lander search."""
