"""The live view of a run: ``bench monitor`` serves a page fed from the bus (or a recorded
run played back), drawn with plotly.js from the monitor itself."""
