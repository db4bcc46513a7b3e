"""The interfaces only: the Gradio app and its tabs, the command line, and the viser and
rerun viewers. Everything they run lives in the layers below."""
