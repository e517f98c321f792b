"""Floor 2, output: atomic files, exports, reports and the helpers every command shares. Uses
geometry."""
