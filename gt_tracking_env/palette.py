"""Robot colours, in robot order, shared by the rendered frames and the evaluation figures:
matplotlib's tab10 (blue, green, purple, orange, cyan, brown, pink, olive)."""

PALETTE = [
    (31, 119, 180), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207),
    (140, 86, 75), (227, 119, 194), (188, 189, 34),
]
#: The same colours as matplotlib colour strings.
PALETTE_HEX = ["#%02x%02x%02x" % rgb for rgb in PALETTE]
