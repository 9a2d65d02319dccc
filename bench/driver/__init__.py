"""The driver's brake controller: a pure node (``node``) and its process (``__main__``)."""
