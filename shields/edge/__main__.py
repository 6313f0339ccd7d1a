"""``python -m shields.edge``: the Watcher service process (:func:`transport.main`)."""

from shields.edge.transport import main

main()
