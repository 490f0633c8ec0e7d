"""``python -m dpocc.shards verify DATASET`` (:func:`dpocc.shards.verify.main`)."""

from dpocc.shards.verify import main

raise SystemExit(main())
