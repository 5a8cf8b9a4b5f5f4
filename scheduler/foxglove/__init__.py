"""The Foxglove view: our messages as Foxglove's schemas, the live server and the layout."""
